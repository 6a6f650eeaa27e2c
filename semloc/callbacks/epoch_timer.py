"""EpochTimer: logs ``train/epoch_s``, the wall time of each training epoch.

With ``train/cache_refresh_s`` (the descriptor-cache refresh time of the epoch) and
``train/tuples`` it gives the training throughput and the share of time spent
mining, in TensorBoard and for the benchmarks.
"""

from __future__ import annotations

import time

import lightning as L


class EpochTimer(L.Callback):
    """Log the seconds of each training epoch (validation excluded)."""

    def __init__(self) -> None:
        self._start = 0.0

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._start = time.perf_counter()

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        pl_module.log("train/epoch_s", time.perf_counter() - self._start, on_epoch=True)
