"""DataLoader settings chosen for the machine at hand (``num_workers: auto``).

Decoding and resizing an image costs about 1.3 ms here, a forward pass of the demo
network several times that, so image loading is a small share of a step and worker
processes pay only when cores are left over after the model's own threads. On this
2-core CPU they cost throughput (``scripts/bench_extract.py``, ``loader_workers`` in
``benchmarks/results/extract.json``), so ``auto`` gives no worker up to 2 usable cores
and half of the cores above that (at most :data:`MAX_AUTO_WORKERS`), each kept alive
across epochs (``persistent_workers``). Memory is pinned only when CUDA is there to
copy from it.
"""

from __future__ import annotations

import os
from typing import Any, Final, Literal

import torch

AUTO: Final = "auto"
Workers = int | Literal["auto"]
MAX_AUTO_WORKERS = 4


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask, else the machine's count)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def resolve_workers(setting: Workers) -> int:
    """Worker processes for ``setting``: the number given, or the ``auto`` choice above."""
    if setting != AUTO:
        return int(setting)
    cores = usable_cores()
    return 0 if cores <= 2 else min(MAX_AUTO_WORKERS, cores // 2)


def loader_options(setting: Workers) -> dict[str, Any]:
    """``num_workers``, ``persistent_workers`` and ``pin_memory`` keyword arguments of a
    :class:`torch.utils.data.DataLoader` for the ``num_workers`` setting ``setting``."""
    workers = resolve_workers(setting)
    return {
        "num_workers": workers,
        "persistent_workers": workers > 0,
        "pin_memory": torch.cuda.is_available(),
    }
