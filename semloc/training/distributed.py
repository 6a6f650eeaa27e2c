"""What semloc's own state needs when a fit runs on several processes (Lightning ``ddp``).

Lightning's DDP runs one copy of the fit per process (rank), gives each rank a shard of
the training batches and averages the gradients. The tasks keep state that Lightning
knows nothing of: the mining cache, which each rank must hold whole but which should be
computed once, and the validation descriptors, which each rank computes for its shard
of the images but which recall needs whole. These helpers serve them:

- :func:`rank_rows`: the contiguous rows of a table that this rank describes;
- :func:`gather_rows`: every rank's rows, concatenated in rank order (row counts may
  differ between ranks), which reassembles such shares;
- :func:`gather_table`: rows that carry their table index, put in table order, each
  once (a sampler that pads the ranks to even shards repeats a few);
- :func:`sum_over_ranks` and :func:`gather_objects`.

They use the default process group of ``torch.distributed`` (gloo on CPUs, NCCL on GPUs:
``device`` is where NCCL needs the tensors, the module's device). Without one (a single
process) each returns its input, so that a one-process fit computes what it did before.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor

Device = torch.device | str


def world_size() -> int:
    """Processes in the default group; 1 without one."""
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def rank() -> int:
    """This process's rank in the default group; 0 without one."""
    return dist.get_rank() if world_size() > 1 else 0


def rank_rows(n: int) -> np.ndarray:
    """The rows of an ``n``-row table that this rank takes: a contiguous block, the blocks
    of ranks 0, 1, ... in order covering ``0..n-1`` once (so :func:`gather_rows` of
    per-row results is the table's in row order)."""
    size, me = world_size(), rank()
    return np.arange(n * me // size, n * (me + 1) // size)


def _gather_counts(count: int, device: Device) -> list[int]:
    """Every rank's ``count``, in rank order."""
    mine = torch.tensor([count], dtype=torch.int64, device=device)
    counts = [torch.empty_like(mine) for _ in range(world_size())]
    dist.all_gather(counts, mine)
    return [int(c) for c in counts]


def gather_rows(rows: Tensor, device: Device = "cpu") -> Tensor:
    """Every rank's ``rows`` concatenated in rank order, on ``rows``'s device.

    The ranks may hold different numbers of rows (the trailing dimensions and the dtype
    must agree): each pads its rows to the longest for the all-gather, then the padding
    is cut off.
    """
    if world_size() == 1:
        return rows
    counts = _gather_counts(len(rows), device)
    padded = rows.new_zeros((max(counts), *rows.shape[1:]), device=device)
    padded[: len(rows)] = rows
    gathered = [torch.empty_like(padded) for _ in counts]
    dist.all_gather(gathered, padded)
    return torch.cat([part[:n] for part, n in zip(gathered, counts, strict=True)]).to(rows.device)


def gather_table(values: Tensor, index: Tensor, n: int, device: Device = "cpu") -> Tensor | None:
    """The ``n`` rows of a table from the rows that every rank holds.

    ``values[j]`` is table row ``index[j]``. Row ``i`` of the result is the row indexed
    ``i`` on whichever rank holds it; a row that several ranks hold (the same image on
    two ranks: descriptors equal up to float rounding) is taken from the lowest rank.
    None when some row of ``0..n-1`` is on no rank (a partial pass, e.g.
    ``limit_val_batches``): then on every rank, as every rank sees the same rows.
    """
    values, index = gather_rows(values, device), gather_rows(index, device)
    rows = index.cpu().numpy()
    if len(rows) and (rows.min() < 0 or rows.max() >= n):
        raise ValueError(f"table indices must lie in 0..{n - 1}, got {rows.min()}..{rows.max()}")
    present, first = np.unique(rows, return_index=True)  # sorted: 0..n-1 when none is missing
    if len(present) != n:
        return None
    return values[torch.from_numpy(first).to(values.device)]


def sum_over_ranks(value: int, device: Device = "cpu") -> int:
    """The sum of every rank's ``value``."""
    if world_size() == 1:
        return value
    total = torch.tensor(value, dtype=torch.int64, device=device)
    dist.all_reduce(total, op=dist.ReduceOp.SUM)
    return int(total)


def gather_objects(obj: Any) -> list[Any]:
    """Every rank's picklable ``obj``, in rank order (``[obj]`` with one process)."""
    if world_size() == 1:
        return [obj]
    gathered: list[Any] = [None] * world_size()
    dist.all_gather_object(gathered, obj)
    return gathered
