"""Stopping on SIGTERM / SIGINT: the one exception a stop raises and the handler that
takes the signals for a block of work.

A bottom-layer module (it imports nothing of semloc), because every long job stops the
same way: a fit (:class:`~semloc.callbacks.interrupt.InterruptCheckpoint`), a pipeline
stage (:mod:`semloc.pipeline.runner`), a map build (:mod:`semloc.zoo.mapbuild`) and the
command line (:mod:`semloc.cli`, which turns :class:`Interrupted` into exit 143 / 130).
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class Interrupted(BaseException):
    """SIGTERM or SIGINT stopped the command; ``exit_code`` is 128 + the signal's number,
    what a shell reports for a process the signal ended (143, 130).

    A BaseException, as KeyboardInterrupt is: no ``except Exception`` on the way up
    swallows it, every ``finally`` runs (temporary files removed, locks released), and
    the pipeline records no stage that it stopped. ``saved`` is the checkpoint the
    interrupted fit saved to resume from, if any."""

    def __init__(self, signum: int, saved: Path | None = None) -> None:
        self.signal = signal.Signals(signum)
        self.exit_code = 128 + self.signal.value
        self.saved = saved
        resume = f" (saved {saved} to resume from)" if saved else ""
        super().__init__(f"stopped by {self.signal.name}{resume}")


@contextmanager
def handling_stop_signals(react: Callable[[signal.Signals], None]) -> Iterator[None]:
    """Within the block, SIGTERM and SIGINT call ``react(signal)`` in this process and do
    nothing in a process forked from it; the previous handlers come back after it.
    Outside the main thread, where Python sets no handlers, nothing changes (as with
    Lightning's own)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    owner = os.getpid()

    def handler(signum: int, frame: object) -> None:
        if os.getpid() == owner:
            react(signal.Signals(signum))

    previous = {signum: signal.signal(signum, handler) for signum in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)
