"""InterruptCheckpoint: a SIGTERM or SIGINT during a fit stops it cleanly and resumably.

Lightning's own SIGTERM handler only sets ``trainer.received_sigterm``; its loops then
raise ``SIGTERMException`` at the end of the running batch (after its optimizer step and
any validation that follows it). That is a ``SystemExit`` without a code: the command
exits 0 as if the fit had finished, and the partial epoch is not saved. SIGINT is a
KeyboardInterrupt wherever it lands (mid-step too), which Lightning turns into exit 1.
This callback, which :func:`semloc.fit.lightning_cli.run_lightning_cli` gives every
trainer:

- from the start of a fit, takes both signals: the first asks Lightning to stop at the
  end of the batch, or after the validation pass that is running (a resume could not
  finish a half-done pass: the retrieval metrics need all of its embeddings); a second
  one stops at once, keeping the last epoch's checkpoint. DataLoader workers, forked
  from the fit, ignore both: the fit shuts them down when it stops;
- when Lightning stops, saves ``last.ckpt`` where ``ModelCheckpoint(filename="last")``
  keeps it (:func:`last_checkpoint`), so that ``--ckpt_path`` resumes the epoch there;
- and tells ``run_lightning_cli`` which signal came (:meth:`InterruptCheckpoint.interrupted`),
  which raises :class:`~semloc.signals.Interrupted` (exit 143 / 130).
"""

from __future__ import annotations

import signal
from contextlib import ExitStack
from functools import partial
from pathlib import Path

import lightning as L
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.utilities.exceptions import SIGTERMException

from semloc.signals import Interrupted, handling_stop_signals

LAST = "last"


def last_checkpoint(trainer: L.Trainer) -> Path:
    """Where the fit's ``last.ckpt`` goes: the folder of its ``ModelCheckpoint`` (the one
    named ``last`` first; Lightning resolves the folder at setup, to the logger's
    ``<save_dir>/<name>/<version>/checkpoints`` or ``<default_root_dir>/checkpoints``),
    else ``<default_root_dir>/checkpoints``."""
    checkpoints = [cb for cb in trainer.checkpoint_callbacks if isinstance(cb, ModelCheckpoint)]
    checkpoints.sort(key=lambda cb: cb.filename != LAST)
    folders = [cb.dirpath for cb in checkpoints if cb.dirpath]
    folder = Path(folders[0]) if folders else Path(trainer.default_root_dir) / "checkpoints"
    return folder / f"{LAST}{ModelCheckpoint.FILE_EXTENSION}"


def _stop_after_batch(trainer: L.Trainer) -> None:
    """What Lightning's own SIGTERM handler does, which has no public setter: the loops
    stop at the end of the batch (or of the epoch) by raising ``SIGTERMException``."""
    trainer._signal_connector.received_sigterm = True


class InterruptCheckpoint(L.Callback):
    """Stop a fit on SIGTERM / SIGINT at the end of its batch, saving ``last.ckpt`` first.

    ``signum`` is the signal taken (None until one comes), ``saved`` the checkpoint
    written on the stop. The handlers stay until :meth:`restore_signals`, which the
    caller runs after the trainer is done (Lightning's teardown puts back the handlers
    it found, this callback's among them).
    """

    def __init__(self) -> None:
        self.signum: signal.Signals | None = None
        self.saved: Path | None = None
        self._signals = ExitStack()

    def _take_signals(self, trainer: L.Trainer) -> None:
        self._signals.enter_context(handling_stop_signals(partial(self._on_signal, trainer)))

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._take_signals(trainer)  # before the train loader forks its workers

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._take_signals(trainer)  # again: Lightning has set its own SIGTERM handler since

    def _on_signal(self, trainer: L.Trainer, signum: signal.Signals) -> None:
        if self.signum is not None:
            raise Interrupted(signum)
        self.signum = signum
        if not trainer.validating:
            _stop_after_batch(trainer)

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self.signum is not None:
            _stop_after_batch(trainer)

    def on_exception(
        self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException
    ) -> None:
        if isinstance(exception, SIGTERMException) and self.signum is not None:
            self.saved = last_checkpoint(trainer)
            trainer.save_checkpoint(self.saved, weights_only=False)  # resumable: optimizer too

    def restore_signals(self) -> None:
        """Put back the handlers found at the start of the fit."""
        self._signals.close()

    def interrupted(self) -> Interrupted:
        """The :class:`Interrupted` of a stop: the signal taken (SIGTERM when Lightning's
        own handler took it, outside a fit) and the checkpoint saved."""
        return Interrupted(self.signum or signal.SIGTERM, saved=self.saved)
