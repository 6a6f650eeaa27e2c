"""``semloc serve``: a warm HTTP localization service over one loaded localizer bundle.

``semloc localize`` pays for importing torch and loading the bundle (seconds) on every call;
the service pays once and then answers each query in the time of one localization.

Endpoints (every answer is JSON, errors included: ``{"error": "<one line>"}``):

- ``GET /healthz`` -> ``{"status": "ok", "bundle": <name>, "images_in_map": <rows>}``.
- ``POST /localize`` with the image as the raw request body (any ``Content-Type`` but the
  two below), as the multipart/form-data file field ``image``, or as JSON
  ``{"path": "/absolute/path.png"}``: a file on the server's machine, only under the folder
  given as ``--path-root`` (off without it, so that a client cannot make the service read
  arbitrary files, nor learn which exist). The number of
  matches is ``?k=N`` for an upload and ``"k": N`` in the JSON form (default 5, at most the
  bundle's list length ``K``). The answer is the object ``semloc localize --json`` prints
  for one image (:meth:`~semloc.zoo.localizer.Localization.as_dict`).

Errors: 400 for a body that is not a decodable image, a missing or unknown field, a bad
``k``, malformed JSON or multipart, or an unreadable path under the root (the
:class:`~semloc.errors.SemlocInputError` line, with ``request body`` in place of an
upload's temporary file); 403 for the path form when it is off or the path is outside the
root (the same answer whether the file exists or not); 404 for an unknown route; 405 for
a wrong method; 408 for a body not received within ``body_timeout_s``; 413 for a body
above ``max_mb``; 503 while :data:`MAX_READING` bodies are being received or
:data:`MAX_PENDING` queries are waiting for the worker. Bodies are received before a
query is admitted to the worker's queue, each within the timeout, so that clients that
start an upload and never finish it hold neither the queue nor a reading slot for long.
aiohttp's own protocol errors (malformed HTTP, an oversized header, a bad
``Content-Length``) are JSON too (:func:`json_protocol_errors`).
Uploaded bytes are written to a temporary file and localized by path, so that they are
decoded exactly like ``semloc localize``'s files: by :func:`semloc.data.images.open_image`,
whose one size policy refuses a decompression bomb from its header.

Localization runs in a single worker thread (``run_in_executor`` on a one-thread
executor): the event loop stays free to accept requests and answer ``/healthz`` while a
query is being localized, and queries are localized one at a time, in arrival order.
More workers would not help: torch already spreads one inference over the machine's
cores (2 on the development machine), so parallel queries would only compete for them.
The bundle is loaded in that same thread (its load runs the networks once): with torch's
OpenMP (libgomp), inference from a second thread after the first one had run any was
measured 2x slower (about 200 instead of 90 ms a query on the 2-core machine).

``semloc serve`` stops cleanly on SIGTERM or SIGINT (aiohttp's ``run_app``: in-flight
requests are finished, the worker is joined), prints ``semloc serve: stopped`` and exits 0.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import socket
import tempfile
from collections.abc import Awaitable, Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from aiohttp import web, web_protocol, web_server
from aiohttp.web_request import BaseRequest

from semloc.errors import SemlocInputError, check_fields, integer
from semloc.io import json_text
from semloc.zoo.localizer import Localizer

MAX_PENDING = 32
"""Queries admitted at once (localizing or waiting for the worker); more are refused (503)."""
MAX_READING = 128
"""Request bodies received at once; more are refused (503) until one ends or times out."""
BODY_TIMEOUT_S = 10.0
"""Default time a client has to send a whole request body (``semloc serve --body-timeout``)."""
ENDPOINTS = "GET /healthz, POST /localize"
UPLOAD_NAME = "request body"  # how error messages name uploaded bytes

LOCALIZER = web.AppKey("localizer", Localizer)
WORKER = web.AppKey("worker", ThreadPoolExecutor)
ADMITTED = web.AppKey("admitted", asyncio.Semaphore)
READING = web.AppKey("reading", asyncio.Semaphore)
MAX_BYTES = web.AppKey("max_bytes", int)
PATH_ROOT = web.AppKey("path_root", Path)
BODY_TIMEOUT = web.AppKey("body_timeout", float)

log = logging.getLogger(__name__)

Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]
Query = tuple[str | bytes, int | None]
"""What to localize (a path or the uploaded bytes) and the number of matches (None: default)."""


def _error(status: int, message: str, headers: dict[str, str] | None = None) -> web.Response:
    return web.json_response({"error": message}, status=status, headers=headers, dumps=json_text)


def _http_error(request: web.Request, exc: web.HTTPException) -> web.Response:
    """aiohttp's 4xx/5xx (routing, body size) as one JSON line in semloc's wording."""
    where = f"{request.method} {request.path}"
    if isinstance(exc, web.HTTPNotFound):
        return _error(404, f"{where}: no such endpoint (endpoints: {ENDPOINTS})")
    if isinstance(exc, web.HTTPMethodNotAllowed):
        allowed = ", ".join(sorted(exc.allowed_methods))
        return _error(405, f"{where}: method not allowed (use {allowed})", {"Allow": allowed})
    # aiohttp raises this for too many multipart fields too (its text says so): kept as is
    if isinstance(exc, web.HTTPRequestEntityTooLarge) and "form fields" not in (exc.text or ""):
        limit = request.app[MAX_BYTES] / 2**20
        return _error(413, f"{UPLOAD_NAME}: above the {limit:g} MB limit (semloc serve --max-mb)")
    return _error(exc.status, f"{where}: {exc.text or exc.reason}")


@web.middleware
async def _json_errors(request: web.Request, handler: Handler) -> web.StreamResponse:
    """Every failure as ``{"error": ...}``: user errors 400, HTTP errors their status, bugs 500."""
    try:
        return await handler(request)
    except PathRefused as exc:
        return _error(403, str(exc))
    except SemlocInputError as exc:
        return _error(400, str(exc))
    except web.HTTPException as exc:
        if exc.status < 400:
            raise
        return _http_error(request, exc)
    except Exception as exc:
        log.exception("%s %s failed", request.method, request.path)
        return _error(500, f"{request.method} {request.path}: internal error ({exc!r})")


# --------------------------------------------------------------------------- requests
def _k_field(value: Any, localizer: Localizer, where: str) -> int:
    """``k`` checked as an integer in ``[1, K]`` (a query-string value is read as decimal)."""
    if isinstance(value, str) and value.isdecimal():
        value = int(value)
    check_fields({"k": value}, {"k": integer(1, localizer.k)}, where)
    return int(value)


def _only(found: set[str], allowed: set[str], where: str) -> None:
    unknown = sorted(found - allowed)
    if unknown:
        raise SemlocInputError(
            f"{where}: unknown field {unknown[0]!r} (expected {', '.join(sorted(allowed))})"
        )


class PathRefused(SemlocInputError):
    """The JSON path form is off, or its path lies outside the served root (403)."""


def _served_path(path: Any, root: Path | None) -> str:
    """``path`` of the JSON form, resolved, if it lies under ``root``; else
    :class:`PathRefused`, whose text is the same whether the file exists or not."""
    if root is None:
        raise PathRefused(
            f"{UPLOAD_NAME}: path: the JSON path form is off "
            "(semloc serve --path-root DIR serves the images under DIR; or upload the image)"
        )
    if not isinstance(path, str) or not Path(path).is_absolute():
        raise SemlocInputError(
            f"{UPLOAD_NAME}: path: expected an absolute path on the server, got {path!r}"
        )
    resolved = Path(os.path.realpath(path))
    if not resolved.is_relative_to(root):
        raise PathRefused(f"{UPLOAD_NAME}: path: outside the served folder (--path-root)")
    return str(resolved)


async def _json_query(request: web.Request, localizer: Localizer) -> Query:
    """``{"path": "/absolute/path", "k": N}``: a file on the server's machine, under
    ``--path-root``."""
    try:
        body = json.loads(await request.read())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SemlocInputError(f"{UPLOAD_NAME}: not valid JSON ({exc})") from None
    except RecursionError:
        raise SemlocInputError(f"{UPLOAD_NAME}: JSON nested too deeply") from None
    if not isinstance(body, dict) or "path" not in body:
        raise SemlocInputError(f'{UPLOAD_NAME}: expected a JSON object {{"path": ..., "k": ...}}')
    _only(set(body), {"path", "k"}, UPLOAD_NAME)
    path = _served_path(body["path"], request.app.get(PATH_ROOT))
    k = _k_field(body["k"], localizer, UPLOAD_NAME) if "k" in body else None
    return path, k


async def _upload_query(request: web.Request, localizer: Localizer) -> Query:
    """The image as the raw body or as the multipart field ``image``; ``k`` from ``?k=``."""
    _only(set(request.query), {"k"}, "query string")
    k = _k_field(request.query["k"], localizer, "query string") if "k" in request.query else None
    if request.content_type != "multipart/form-data":
        data = await request.read()
    else:
        try:
            form = await request.post()
        except (ValueError, AssertionError, RuntimeError) as exc:  # no boundary, bad parts
            raise SemlocInputError(f"multipart form: malformed ({exc})") from None
        _only(set(form), {"image"}, "multipart form")
        field = form.get("image")
        if not isinstance(field, web.FileField):
            raise SemlocInputError("multipart form: image: expected a file field with the image")
        data = field.file.read()
    if not data:
        raise SemlocInputError(
            f'{UPLOAD_NAME}: empty (expected image bytes, a multipart field "image" or JSON '
            '{"path": ...})'
        )
    return data, k


def localize_to_json(localizer: Localizer, image: str | bytes, k: int | None) -> dict[str, Any]:
    """What ``semloc localize --json`` prints for one image: a path, or uploaded bytes (read
    from a temporary file, so that they go through the same decoding and size policy)."""
    if isinstance(image, str):
        result = localizer.localize(image) if k is None else localizer.localize(image, k=k)
        return result.as_dict()
    with tempfile.NamedTemporaryFile(prefix="semloc-serve-") as upload:
        upload.write(image)
        upload.flush()
        try:
            return localize_to_json(localizer, upload.name, k)
        except SemlocInputError as exc:
            raise SemlocInputError(str(exc).replace(upload.name, UPLOAD_NAME)) from None


def _busy(what: str, limit: int) -> web.Response:
    return _error(503, f"busy: {limit} {what}; retry later", {"Retry-After": "1"})


async def _localize(request: web.Request) -> web.Response:
    """``POST /localize``: receive the query within the body timeout, then localize it in
    the worker thread (the queue admits a query only once its body is in)."""
    reading, admitted = request.app[READING], request.app[ADMITTED]
    if reading.locked():
        return _busy("request bodies are being received", MAX_READING)
    localizer = request.app[LOCALIZER]
    read = _json_query if request.content_type == "application/json" else _upload_query
    timeout = request.app[BODY_TIMEOUT]
    async with reading:
        try:
            image, k = await asyncio.wait_for(read(request, localizer), timeout)
        except TimeoutError:
            return _error(
                408,
                f"{UPLOAD_NAME}: not received within {timeout:g} s (semloc serve --body-timeout)",
            )
    if admitted.locked():
        return _busy("requests are already being localized or waiting", MAX_PENDING)
    async with admitted:
        loop = asyncio.get_running_loop()
        found = await loop.run_in_executor(
            request.app[WORKER], localize_to_json, localizer, image, k
        )
    return web.json_response(found, dumps=json_text)


async def _healthz(request: web.Request) -> web.Response:
    """``GET /healthz``: the bundle is loaded (answered by the event loop, never queued)."""
    localizer = request.app[LOCALIZER]
    health = {"status": "ok", "bundle": localizer.spec["name"]}
    return web.json_response(health | {"images_in_map": len(localizer.map_rows)}, dumps=json_text)


def localization_worker() -> ThreadPoolExecutor:
    """The one thread that loads the localizer and runs every localization (see the module
    docstring for why both happen there)."""
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="semloc-localize")


def make_app(
    localizer: Localizer,
    max_mb: float,
    worker: ThreadPoolExecutor,
    *,
    path_root: str | os.PathLike | None = None,
    body_timeout_s: float = BODY_TIMEOUT_S,
) -> web.Application:
    """The aiohttp application serving ``localizer`` in ``worker`` (the caller's, from
    :func:`localization_worker`, which loaded it); request bodies above ``max_mb`` megabytes
    (2^20 bytes) are refused with 413, bodies not received within ``body_timeout_s``
    seconds with 408. The JSON path form reads images under ``path_root`` only (off when
    None)."""
    if not max_mb > 0:
        raise SemlocInputError(f"--max-mb: expected a number > 0, got {max_mb}")
    if not body_timeout_s > 0:
        raise SemlocInputError(f"--body-timeout: expected a number > 0, got {body_timeout_s}")
    max_bytes = int(max_mb * 2**20)
    app = web.Application(client_max_size=max_bytes, middlewares=[_json_errors])
    app[LOCALIZER], app[WORKER], app[MAX_BYTES] = localizer, worker, max_bytes
    app[ADMITTED], app[READING] = asyncio.Semaphore(MAX_PENDING), asyncio.Semaphore(MAX_READING)
    app[BODY_TIMEOUT] = float(body_timeout_s)
    if path_root is not None:
        root = Path(path_root)
        if not root.is_dir():
            raise SemlocInputError(f"--path-root {root}: not a folder")
        app[PATH_ROOT] = Path(os.path.realpath(root))
    app.router.add_get("/healthz", _healthz, allow_head=False)
    app.router.add_post("/localize", _localize)
    return app


class _JsonErrorHandler(web_protocol.RequestHandler):
    """aiohttp's connection handler, with its own protocol errors (malformed HTTP, an
    oversized header, a bad ``Content-Length``: answered before any application code
    runs, as text/plain) answered as semloc's ``{"error": ...}`` JSON instead."""

    def handle_error(
        self,
        request: BaseRequest,
        status: int = 500,
        exc: BaseException | None = None,
        message: str | None = None,
    ) -> web.StreamResponse:
        plain = super().handle_error(request, status, exc, message)
        reason = " ".join(str(getattr(exc, "message", None) or message or plain.reason).split())
        answer = _error(status, f"malformed request: {reason}" if status < 500 else reason)
        answer.force_close()
        return answer


@contextmanager
def json_protocol_errors() -> Iterator[None]:
    """Within the block, servers that aiohttp starts answer its protocol errors as JSON
    (:class:`_JsonErrorHandler`). aiohttp has no option for this: its ``Server`` builds
    ``aiohttp.web_server.RequestHandler``, which is swapped here and put back after."""
    original = web_server.RequestHandler
    web_server.RequestHandler = _JsonErrorHandler  # type: ignore[misc]
    try:
        yield
    finally:
        web_server.RequestHandler = original  # type: ignore[misc]


# ---------------------------------------------------------------------------- running
def _bound_socket(host: str, port: int) -> socket.socket:
    """A TCP socket bound to ``host:port`` (``port`` 0: a free one), not yet listening: a
    taken port fails at once, before the bundle is loaded, and no client is accepted
    before the service can answer."""
    if not 0 <= port <= 65535:
        raise SemlocInputError(f"--port: expected an integer in [0, 65535], got {port}")
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    except socket.gaierror as exc:
        raise SemlocInputError(f"--host {host!r}: unknown host ({exc.strerror})") from None
    sock = socket.socket(family, kind, proto)
    if os.name == "posix":  # rebinding right after a restart (TIME_WAIT), as aiohttp does
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(address)
    except OSError as exc:
        sock.close()
        raise SemlocInputError(
            f"--host/--port {host}:{port}: cannot listen ({exc.strerror})"
        ) from None
    return sock


def _url(sock: socket.socket) -> str:
    host, port = sock.getsockname()[:2]
    return f"http://[{host}]:{port}" if sock.family == socket.AF_INET6 else f"http://{host}:{port}"


def serve(
    bundle: str | os.PathLike,
    host: str,
    port: int,
    max_mb: float,
    path_root: str | os.PathLike | None = None,
    body_timeout_s: float = BODY_TIMEOUT_S,
) -> None:
    """Load ``bundle`` (a localizer bundle folder or card name) and serve it on ``host:port``
    until SIGTERM or SIGINT (:func:`make_app` for the other settings); prints one line with
    the URL (the real port when ``port`` is 0) once it listens, and ``semloc serve:
    stopped`` at the end."""
    with _bound_socket(host, port) as sock, localization_worker() as worker:
        localizer = worker.submit(Localizer.load, bundle).result()
        app = make_app(
            localizer, max_mb, worker, path_root=path_root, body_timeout_s=body_timeout_s
        )
        ready = (
            f"semloc serve: {localizer.spec['name']} ({len(localizer.map_rows)} map images) on "
            f"{_url(sock)} ({ENDPOINTS}; SIGTERM or Ctrl+C stops)"
        )
        with json_protocol_errors():
            web.run_app(
                app, sock=sock, print=lambda _banner: print(ready, flush=True), access_log=None
            )
    print("semloc serve: stopped", flush=True)
