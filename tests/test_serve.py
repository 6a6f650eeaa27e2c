"""``semloc serve``: the real aiohttp server on a free port, asked by a real aiohttp client."""

import asyncio
import io
import json
import os
import signal
import struct
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest
from aiohttp import ClientSession, FormData, web
from PIL import Image

from semloc.cli import main
from semloc.zoo.localizer import Localizer
from semloc.zoo.serve import localization_worker, make_app

REPO = Path(__file__).resolve().parents[1]
LOCALIZER = "localizer-synthtown-small"
SAMPLE = REPO / "zoo" / "samples" / "night-000112.png"
MAX_MB = 1.0  # the test server's body limit


@pytest.fixture(scope="module")
def worker() -> Iterator[ThreadPoolExecutor]:
    """The thread that loads the localizer and runs all its inference, as in semloc serve."""
    with localization_worker() as pool:
        yield pool


@pytest.fixture(scope="module")
def localizer(worker: ThreadPoolExecutor) -> Localizer:
    return worker.submit(Localizer.load, LOCALIZER).result()


@pytest.fixture(scope="module")
def url(localizer: Localizer, worker: ThreadPoolExecutor) -> Iterator[str]:
    """The service on a free port of 127.0.0.1, its event loop in a background thread."""
    loop = asyncio.new_event_loop()
    runner = web.AppRunner(make_app(localizer, MAX_MB, worker))
    loop.run_until_complete(runner.setup())
    loop.run_until_complete(web.TCPSite(runner, "127.0.0.1", 0).start())
    host, port = runner.addresses[0][:2]
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    yield f"http://{host}:{port}"
    asyncio.run_coroutine_threadsafe(runner.cleanup(), loop).result(timeout=30)
    loop.call_soon_threadsafe(loop.stop)
    thread.join()
    loop.close()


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
        ({"path": "/nonexistent/q.png"}, "/nonexistent/q.png: image file not found"),
        ({"path": str(SAMPLE), "k": 0}, "request body: k: expected an integer in [1, 10], got 0"),
    ],
)
def test_a_bad_json_request_is_a_400_naming_the_field(url, request_json, message):
    status, answer = call("POST", f"{url}/localize", json=request_json)
    assert status == 400
    assert answer["error"].startswith(message)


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
