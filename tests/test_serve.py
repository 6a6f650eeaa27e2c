"""``semloc serve``: the real aiohttp server on a free port, asked by a real aiohttp client."""

import asyncio
import io
import json
import os
import signal
import socket
import struct
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from aiohttp import ClientSession, FormData, web
from PIL import Image

from semloc.cli import main
from semloc.zoo.localizer import Localizer
from semloc.zoo.serve import BODY_TIMEOUT_S as SERVE_BODY_TIMEOUT_S
from semloc.zoo.serve import json_protocol_errors, localization_worker, make_app

REPO = Path(__file__).resolve().parents[1]
LOCALIZER = "localizer-synthtown-small"
SAMPLES = REPO / "zoo" / "samples"
SAMPLE = SAMPLES / "night-000112.png"
MAX_MB = 1.0  # the test server's body limit
BODY_TIMEOUT_S = 2.0  # the test server's time for a whole body


@pytest.fixture(scope="module")
def worker() -> Iterator[ThreadPoolExecutor]:
    """The thread that loads the localizer and runs all its inference, as in semloc serve."""
    with localization_worker() as pool:
        yield pool


@pytest.fixture(scope="module")
def localizer(worker: ThreadPoolExecutor) -> Localizer:
    return worker.submit(Localizer.load, LOCALIZER).result()


@contextmanager
def serving(app: web.Application) -> Iterator[str]:
    """``app`` on a free port of 127.0.0.1, its event loop in a background thread, with
    aiohttp's protocol errors as JSON (as ``semloc serve`` runs it); yields the URL."""
    loop = asyncio.new_event_loop()
    with json_protocol_errors():  # connections are handled while it is in force
        runner = web.AppRunner(app)
        loop.run_until_complete(runner.setup())
        loop.run_until_complete(web.TCPSite(runner, "127.0.0.1", 0).start())
        host, port = runner.addresses[0][:2]
        thread = threading.Thread(target=loop.run_forever, daemon=True)
        thread.start()
        try:
            yield f"http://{host}:{port}"
        finally:
            asyncio.run_coroutine_threadsafe(runner.cleanup(), loop).result(timeout=30)
            loop.call_soon_threadsafe(loop.stop)
            thread.join()
            loop.close()


@pytest.fixture(scope="module")
def url(localizer: Localizer, worker: ThreadPoolExecutor) -> Iterator[str]:
    """The service, serving the JSON path form for the zoo's samples, a body within 2 s."""
    app = make_app(localizer, MAX_MB, worker, path_root=SAMPLES, body_timeout_s=BODY_TIMEOUT_S)
    with serving(app) as address:
        yield address


def call(method: str, url: str, **kwargs: Any) -> tuple[int, Any]:
    """One request with a fresh client: ``(status, decoded JSON body)``."""

    async def go() -> tuple[int, Any]:
        async with ClientSession() as session, session.request(method, url, **kwargs) as r:
            return r.status, await r.json(content_type=None)

    return asyncio.run(go())


@pytest.fixture(scope="module")
def expected(localizer: Localizer, worker: ThreadPoolExecutor) -> Callable[..., dict]:
    """What ``semloc localize --json`` prints for an image path, as it travels in JSON."""

    def localized(path: Path, **kwargs: int) -> dict:
        found = worker.submit(localizer.localize, str(path), **kwargs).result()
        return json.loads(json.dumps(found.as_dict()))

    return localized


def test_healthz_names_the_bundle_and_its_map(url, localizer):
    status, body = call("GET", f"{url}/healthz")
    assert status == 200
    assert body == {"status": "ok", "bundle": LOCALIZER, "images_in_map": len(localizer.table)}


def test_uploaded_bytes_are_localized_like_the_file(url, expected):
    status, body = call(
        "POST", f"{url}/localize", data=SAMPLE.read_bytes(), headers={"Content-Type": "image/png"}
    )
    assert status == 200
    assert body == expected(SAMPLE)
    assert len(body["matches"]) == 5  # semloc localize's default k


def test_a_multipart_upload_and_k_from_the_query_string(url, expected):
    form = FormData()
    form.add_field("image", SAMPLE.read_bytes(), filename=SAMPLE.name, content_type="image/png")
    status, body = call("POST", f"{url}/localize?k=2", data=form)
    assert status == 200
    assert body == expected(SAMPLE, k=2)


def test_a_json_path_request(url, expected):
    sample = REPO / "zoo" / "samples" / "snow-000134.png"
    status, body = call("POST", f"{url}/localize", json={"path": str(sample), "k": 3})
    assert status == 200
    assert body == expected(sample, k=3)


def _png_claiming(width: int, height: int) -> bytes:
    """A 1x1 PNG whose header claims ``width`` x ``height`` pixels (a decompression bomb)."""
    buffer = io.BytesIO()
    Image.new("RGB", (1, 1)).save(buffer, format="PNG")
    data = bytearray(buffer.getvalue())
    ihdr = struct.pack(">II", width, height) + data[24:29]  # the IHDR data: size, then depth...
    data[16:33] = ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    return bytes(data)


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (b"certainly not an image", "request body: corrupt or unreadable image"),
        (_png_claiming(20_000, 20_000), "request body: image is above the 64 Mpx limit"),
        (b"", "request body: empty"),
    ],
)
def test_a_body_that_is_not_an_image_is_a_400_naming_it(url, body, message):
    status, answer = call("POST", f"{url}/localize", data=body)
    assert status == 400
    assert answer["error"].startswith(message)
    assert "\n" not in answer["error"] and "semloc-serve-" not in answer["error"]


@pytest.mark.parametrize(
    ("request_json", "message"),
    [
        ({"k": 2}, 'request body: expected a JSON object {"path": ..., "k": ...}'),
        ({"path": str(SAMPLE), "size": 3}, "request body: unknown field 'size' (expected k, path)"),
        ({"path": "zoo/samples/night-000112.png"}, "request body: path: expected an absolute"),
        ({"path": str(SAMPLES / "missing.png")}, "missing.png: image file not found"),
        ({"path": str(SAMPLE), "k": 0}, "request body: k: expected an integer in [1, 10], got 0"),
    ],
)
def test_a_bad_json_request_is_a_400_naming_the_field(url, request_json, message):
    status, answer = call("POST", f"{url}/localize", json=request_json)
    assert status == 400
    assert message in answer["error"]


@pytest.mark.parametrize(
    "path", ["/etc/shadow", "/nonexistent/q.png", f"{SAMPLES}/../../README.md"]
)
def test_a_path_outside_the_served_folder_is_a_403_that_tells_nothing(url, path):
    status, answer = call("POST", f"{url}/localize", json={"path": path})
    assert (status, answer["error"]) == (
        403,
        "request body: path: outside the served folder (--path-root)",
    )


def test_the_json_path_form_is_off_without_a_path_root(localizer, worker):
    with serving(make_app(localizer, MAX_MB, worker)) as address:
        status, answer = call("POST", f"{address}/localize", json={"path": str(SAMPLE)})
        assert status == 403 and "the JSON path form is off" in answer["error"]
        status, _ = call("POST", f"{address}/localize", data=SAMPLE.read_bytes())
        assert status == 200  # uploads still work


@pytest.mark.parametrize(
    ("headers", "body", "message"),
    [
        ({"Content-Type": "application/json"}, b"[" * 100_000, "JSON nested too deeply"),
        ({"Content-Type": "multipart/form-data"}, b"--x\r\n", "multipart form: malformed"),
    ],
    ids=["nested-json", "multipart-without-boundary"],
)
def test_malformed_bodies_are_400_not_500(url, headers, body, message):
    status, answer = call("POST", f"{url}/localize", data=body, headers=headers)
    assert status == 400 and message in answer["error"]


def _raw(address: str, request: bytes) -> tuple[int, str, dict]:
    """Send raw bytes to the service; its status, Content-Type and JSON body."""
    host, port = address.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=10) as sock:
        sock.sendall(request)
        data = b""
        while chunk := sock.recv(65536):
            data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    fields = dict(line.split(": ", 1) for line in lines[1:])
    return int(lines[0].split()[1]), fields["Content-Type"], json.loads(body)


@pytest.mark.parametrize(
    "request_bytes",
    [
        b"NOT AN HTTP REQUEST\r\n\r\n",
        b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: " + b"a" * 100_000 + b"\r\n\r\n",
        b"POST /localize HTTP/1.1\r\nHost: x\r\nContent-Length: -3\r\n\r\n",
    ],
    ids=["not-http", "100-kB-header", "bad-content-length"],
)
def test_aiohttp_protocol_errors_are_json(url, request_bytes):
    status, content_type, answer = _raw(url, request_bytes)
    assert 400 <= status < 500
    assert content_type.startswith("application/json")
    assert answer["error"].startswith("malformed request:") and "\n" not in answer["error"]


def test_stalled_uploads_hold_no_slot_a_real_request_needs(url, expected):
    """32 clients start a body and never finish it: a real request is still answered at
    once, and each stalled one gets a 408 after the body timeout."""
    host, port = url.removeprefix("http://").split(":")
    stalled = []
    for _ in range(32):
        sock = socket.create_connection((host, int(port)))
        sock.sendall(b"POST /localize HTTP/1.1\r\nHost: x\r\nContent-Length: 5000\r\n\r\nabc")
        stalled.append(sock)
    try:
        started = time.monotonic()
        status, body = call("POST", f"{url}/localize", data=SAMPLE.read_bytes())
        assert status == 200 and body == expected(SAMPLE)
        assert time.monotonic() - started < 5.0
        for sock in stalled:
            sock.settimeout(BODY_TIMEOUT_S + 10)
            assert sock.recv(4096).split(b"\r\n")[0].endswith(b"408 Request Timeout")
    finally:
        for sock in stalled:
            sock.close()


def test_the_command_line_default_body_timeout_is_the_service_default():
    from semloc.cli import build_parser

    args = build_parser().parse_args(["serve", "--bundle", LOCALIZER])
    assert args.body_timeout == SERVE_BODY_TIMEOUT_S and args.path_root is None


def test_a_bad_k_in_the_query_string_is_a_400(url):
    status, answer = call("POST", f"{url}/localize?k=ten", data=SAMPLE.read_bytes())
    assert (status, answer["error"]) == (
        400,
        "query string: k: expected an integer in [1, 10], got 'ten'",
    )


def test_an_oversized_body_is_a_413(url):
    status, answer = call("POST", f"{url}/localize", data=b"\0" * int(1.5 * MAX_MB * 2**20))
    assert status == 413
    assert answer["error"] == "request body: above the 1 MB limit (semloc serve --max-mb)"


def test_unknown_routes_and_wrong_methods_are_json_404_and_405(url):
    status, answer = call("GET", f"{url}/nowhere")
    assert (status, answer["error"]) == (
        404,
        "GET /nowhere: no such endpoint (endpoints: GET /healthz, POST /localize)",
    )
    status, answer = call("GET", f"{url}/localize")
    assert (status, answer["error"]) == (405, "GET /localize: method not allowed (use POST)")


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_semloc_serve_prints_its_url_and_exits_0_on_a_signal(signum, capsys):
    # in this process (no second torch import): a thread waits for the line, asks /healthz,
    # then signals the process, whose handler (aiohttp's run_app) stops the server
    seen: list[str] = []

    def client() -> None:
        deadline = time.monotonic() + 60
        try:
            while " on http://" not in "".join(seen) and time.monotonic() < deadline:
                time.sleep(0.05)
                seen.append(capsys.readouterr().out)
            address = "".join(seen).split(" on ")[1].split()[0]
            seen.append(f"healthz {call('GET', f'{address}/healthz')[0]}\n")
        finally:
            os.kill(os.getpid(), signum)

    thread = threading.Thread(target=client)
    thread.start()
    code = main(["serve", "--bundle", LOCALIZER, "--port", "0"])
    thread.join()
    out = "".join(seen) + capsys.readouterr().out
    assert code == 0
    ready, health, stopped = out.strip().splitlines()
    assert ready.startswith(f"semloc serve: {LOCALIZER} (408 map images) on http://127.0.0.1:")
    assert not ready.split(" on ")[1].split()[0].endswith(":0")  # the port picked, not 0
    assert (health, stopped) == ("healthz 200", "semloc serve: stopped")
