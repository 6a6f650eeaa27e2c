"""Latency and memory of ``semloc serve`` under real HTTP load, for a 10k-image prior map.

The demo localizer (``zoo/bundles/localizer-synthtown-small``) with its map tiled to
``--map-size`` rows exactly as ``scripts/bench_localize.py`` tiles it (its ``_tiled_map``),
written as a real localizer bundle in a temporary folder, is served by ``semloc serve
--port 0`` in a subprocess. An aiohttp client posts the bytes of the zoo/samples PNGs in
rotation (raw body, ``Content-Type: image/png``) over keep-alive connections and times
each request end to end (upload, localization, JSON answer):

- latency: ``--latency-requests`` requests from 1 and from 4 concurrent clients (p50,
  p95, throughput); the server localizes one query at a time, so at 4 clients a request
  also waits for the ones ahead of it;
- memory: ``--requests`` requests from 4 clients, the server's resident set size (VmRSS
  of /proc/<pid>/status) sampled before the first and after every ``--sample-every``
  completed requests; the curve, first vs last sample and the least-squares slope tell
  whether it grows beyond noise (the residual spread of that line).

Every answer must be a 200 identical to the first answer for the same image. The server
is stopped with SIGTERM at the end (its exit code is recorded). The client runs on the
same 2 cores as the server. Writes benchmarks/results/serve.json.
Usage: python scripts/bench_serve.py [--requests 10000] [--latency-requests 300]
"""

from __future__ import annotations

import argparse
import asyncio
import copy
import datetime
import itertools
import json
import os
import platform
import shutil
import signal
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import aiohttp
import numpy as np
from bench_localize import BUNDLE, REPO, _tiled_map

from semloc.hardware import cpu_record
from semloc.io import write_json_atomic, write_with_atomic
from semloc.retrieval.index import STORE_KEYS
from semloc.zoo.bundle import write_yaml, writing_bundle
from semloc.zoo.localizer import LOCALIZER_FILE, Localizer

CLIENTS = (1, 4)
SOAK_CLIENTS = 4
READY_TIMEOUT_S = 600  # importing torch and verifying the bundle, on busy cores


def _write_tiled_bundle(target: Path, map_size: int, noise: float) -> dict[str, Any]:
    """The demo localizer with its map tiled to ``map_size`` rows, as a bundle at ``target``
    (models and fusion reference copied; indexes, table and ``localizer.yaml`` rewritten)."""
    localizer = Localizer.load(BUNDLE)
    source = localizer.folder
    store_meta = {m: {k: i.meta.get(k) for k in STORE_KEYS} for m, i in localizer.indexes.items()}
    map_info = _tiled_map(localizer, map_size, noise)
    spec = copy.deepcopy(localizer.spec)
    spec["name"] = f"{BUNDLE}-tiled-{map_size}"
    spec["map"]["count"] = map_size
    with writing_bundle(target) as tmp:
        shutil.copytree(source / "models", tmp / "models")
        for rel in (spec["fusion"]["reference"], spec["map"]["thumbnails"]["file"]):
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(source / rel, tmp / rel)  # thumbnails: --viz only, never read here
        for method, index in localizer.indexes.items():
            index.meta |= store_meta[method] | {"paths": localizer.table.paths()}
            index.save(tmp / spec["map"]["indexes"][method])
        localizer.table.save(tmp / spec["map"]["table"])
        write_yaml(tmp / LOCALIZER_FILE, spec)
    return map_info


def _rss_mb(pid: int) -> float:
    """Resident set size of process ``pid`` now (VmRSS), in MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"/proc/{pid}/status has no VmRSS")


class Load:
    """Posts the sample images in rotation and checks every answer against the first one."""

    def __init__(self, session: aiohttp.ClientSession, url: str, bodies: list[bytes]) -> None:
        self.session, self.url, self.bodies = session, f"{url}/localize", bodies
        self.first: dict[int, Any] = {}
        self.failures: list[str] = []

    async def run(
        self, requests: int, clients: int, done: Callable[[int], None] | None = None
    ) -> list[float]:
        """Milliseconds of each of ``requests`` requests from ``clients`` concurrent clients;
        ``done(n)`` is called after the n-th completed request."""
        latencies: list[float] = []
        numbers = itertools.count()

        async def client() -> None:
            while (i := next(numbers)) < requests:
                image = i % len(self.bodies)
                start = time.perf_counter()
                async with self.session.post(
                    self.url, data=self.bodies[image], headers={"Content-Type": "image/png"}
                ) as response:
                    answer = await response.json()
                latencies.append((time.perf_counter() - start) * 1e3)
                if response.status != 200 or self.first.setdefault(image, answer) != answer:
                    self.failures.append(f"image {image}: {response.status} {answer}"[:300])
                if done is not None:
                    done(len(latencies))

        await asyncio.gather(*(client() for _ in range(clients)))
        return latencies


def _latency(latencies: list[float], wall_s: float) -> dict[str, float]:
    return {
        "p50_ms": round(float(np.percentile(latencies, 50)), 1),
        "p95_ms": round(float(np.percentile(latencies, 95)), 1),
        "mean_ms": round(statistics.fmean(latencies), 1),
        "max_ms": round(max(latencies), 1),
        "requests_per_s": round(len(latencies) / wall_s, 2),
    }


def _rss_trend(curve: list[tuple[int, float]]) -> dict[str, Any]:
    """First vs last sample, the least-squares slope, and whether the growth exceeds noise:
    last - first above 3x the residual standard deviation of the fitted line and above 1%
    of the first sample."""
    done, rss = (np.array(column, dtype=float) for column in zip(*curve, strict=True))
    slope, intercept = np.polyfit(done, rss, 1)
    noise = float(np.std(rss - (slope * done + intercept)))
    growth = float(rss[-1] - rss[0])
    return {
        "first_mb": round(float(rss[0]), 1),
        "last_mb": round(float(rss[-1]), 1),
        "max_mb": round(float(rss.max()), 1),
        "growth_mb": round(growth, 1),
        "slope_mb_per_1000_requests": round(float(slope) * 1000, 3),
        "residual_std_mb": round(noise, 2),
        "grows_beyond_noise": bool(growth > 3 * noise and growth > 0.01 * rss[0]),
    }


async def _bench(args: argparse.Namespace, bundle: Path) -> dict[str, Any]:
    command = [sys.executable, "-m", "semloc.cli", "serve", "--bundle", str(bundle), "--port", "0"]
    server = await asyncio.create_subprocess_exec(
        *command, stdout=asyncio.subprocess.PIPE, env={**os.environ, "PYTHONUNBUFFERED": "1"}
    )
    assert server.stdout is not None
    try:
        started = time.perf_counter()
        ready = (await asyncio.wait_for(server.stdout.readline(), READY_TIMEOUT_S)).decode()
        if " on http://" not in ready:
            raise RuntimeError(f"semloc serve did not start: {ready!r}")
        url = ready.split(" on ")[1].split()[0]
        report: dict[str, Any] = {"startup_s": round(time.perf_counter() - started, 1)}
        report["server_rss_after_startup_mb"] = round(_rss_mb(server.pid), 1)
        samples = sorted((REPO / "zoo" / "samples").glob("*.png"))
        bodies = [path.read_bytes() for path in samples]
        connector = aiohttp.TCPConnector(limit=max(*CLIENTS, SOAK_CLIENTS))
        async with aiohttp.ClientSession(connector=connector) as session:
            async with session.get(f"{url}/healthz") as response:
                report["healthz"] = await response.json()
            load = Load(session, url, bodies)
            await load.run(3 * len(bodies), 1)  # warm-up; the reference answers
            report["latency"] = {}
            for clients in CLIENTS:
                start = time.perf_counter()
                latencies = await load.run(args.latency_requests, clients)
                wall = time.perf_counter() - start
                report["latency"][f"{clients}_clients"] = _latency(latencies, wall)
                print(f"{clients} client(s): {report['latency'][f'{clients}_clients']}")
            curve = [(0, _rss_mb(server.pid))]

            def sample(done: int) -> None:
                if done % args.sample_every == 0 or done == args.requests:
                    curve.append((done, _rss_mb(server.pid)))
                    print(f"{done} requests: server RSS {curve[-1][1]:.1f} MB", flush=True)

            start = time.perf_counter()
            soak = await load.run(args.requests, SOAK_CLIENTS, sample)
            wall = time.perf_counter() - start
        report["memory"] = {
            "requests": args.requests,
            "clients": SOAK_CLIENTS,
            "latency": _latency(soak, wall),
            "rss_curve": [{"requests": n, "rss_mb": round(mb, 1)} for n, mb in curve],
            **_rss_trend(curve),
        }
        report["failed_answers"] = len(load.failures)
        report["failed_examples"] = load.failures[:5]
        report["query_images"] = [p.name for p in samples]
    finally:
        if server.returncode is None:
            server.send_signal(signal.SIGTERM)
        rest = await asyncio.wait_for(server.stdout.read(), 60)
        await server.wait()
    report["server_stop"] = {
        "signal": "SIGTERM",
        "exit_code": server.returncode,
        "last_line": rest.decode().strip().splitlines()[-1] if rest.strip() else "",
    }
    return report


def plot_rss(report: dict[str, Any], target: Path) -> None:
    """The server's RSS against the requests answered (the memory run), as a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    memory = report["memory"]
    curve = memory["rss_curve"]
    fig = Figure(figsize=(5.5, 3.4), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot([p["requests"] for p in curve], [p["rss_mb"] for p in curve], marker="o")
    low = min(p["rss_mb"] for p in curve)
    ax.set(
        title=f"semloc serve, {memory['clients']} clients, {report['map']['rows']:,} map images",
        xlabel="requests answered",
        ylabel="server RSS (MB)",
        ylim=(low - 10, low + 10),  # a +-10 MB window: growth would show
    )
    ax.grid(alpha=0.3)
    write_with_atomic(target, lambda path: fig.savefig(path, dpi=100))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=10_000, help="memory run (4 clients)")
    parser.add_argument("--latency-requests", type=int, default=300, help="per concurrency level")
    parser.add_argument("--sample-every", type=int, default=500, help="RSS sample interval")
    parser.add_argument("--map-size", type=int, default=10_000)
    parser.add_argument("--noise", type=float, default=0.5)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks/results/serve.json")
    parser.add_argument(
        "--plot-only", action="store_true", help="redraw the RSS plot of an existing --out"
    )
    args = parser.parse_args()
    plot = args.out.with_name(args.out.stem + "_rss.png")
    if args.plot_only:
        plot_rss(json.loads(args.out.read_text()), plot)
        return

    with tempfile.TemporaryDirectory(prefix="bench-serve-") as tmp:
        bundle = Path(tmp) / "localizer"
        map_info = _write_tiled_bundle(bundle, args.map_size, args.noise)
        measured = asyncio.run(_bench(args, bundle))
    report = {
        "cpu": cpu_record(),
        "what": "semloc serve (aiohttp, one localization worker thread) under HTTP load: "
        "POST /localize with the raw bytes of a 160x120 PNG, timed end to end by an aiohttp "
        "client on keep-alive connections; server RSS from /proc/<pid>/status VmRSS",
        "command": " ".join(["python", "scripts/bench_serve.py", *sys.argv[1:]]),
        "server_command": "semloc serve --bundle <the tiled bundle> --port 0",
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "bundle": BUNDLE,
        "map": map_info
        | {"how": "scripts/bench_localize.py's _tiled_map, written as a localizer bundle"},
        "latency_requests_per_run": args.latency_requests,
        **measured,
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "aiohttp": aiohttp.__version__,
            "note": "2 cores shared by the server, the client and other jobs: upper bounds",
        },
    }
    write_json_atomic(args.out, report)
    plot_rss(report, plot)
    memory = report["memory"]
    print(
        f"{args.out}: RSS {memory['first_mb']} -> {memory['last_mb']} MB "
        f"(grows beyond noise: {memory['grows_beyond_noise']})"
    )


if __name__ == "__main__":
    main()
