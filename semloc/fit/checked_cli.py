"""LightningCLI whose configuration errors are one line, and a parse that trains nothing.

Out of the box LightningCLI (jsonargparse) answers an unknown key, a wrong type or a
missing file with a 70-line usage dump, and a value the types let through but that
cannot train (``max_epochs=-5``, ``batch_size=0``) with a traceback from wherever it is
first used. :class:`CheckedCLI` turns both into a
:class:`~semloc.errors.SemlocInputError` naming the dotted field — the CLI's one line
and exit code 2 — and leaves the full usage to ``--help``. :func:`check_arguments` is
the same parse without building anything, so that the pipeline refuses a bad training
section before its first stage.

``predict`` also takes ``--out``, the folder of the descriptor stores it writes (one per
traversal, through :class:`~semloc.callbacks.prediction_writer.DescriptorPredictionWriter`),
and holds no predictions in memory (``return_predictions`` false).

Imported only when a Lightning command runs (it imports Lightning).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.cli import LightningCLI

from semloc.callbacks.prediction_writer import DescriptorPredictionWriter
from semloc.data.datamodule import GeoDataModule
from semloc.errors import SemlocInputError, check_fields, integer, optional
from semloc.hardware import require_native_bf16

SUBCOMMANDS = ("fit", "validate", "test", "predict")
# raise ArgumentError instead of printing the usage and exiting, on every parser
_RAISING = {"exit_on_error": False}
PARSER_KWARGS: dict[str, Any] = {**_RAISING, **{name: dict(_RAISING) for name in SUBCOMMANDS}}


def _plain(text: str) -> str:
    """``Expected a <class 'int'>`` -> ``expected int`` (dotted classes to their last name)."""
    text = re.sub(r"<class '([\w.]+)'>", lambda m: m.group(1).rsplit(".", 1)[-1], text)
    return re.sub(r"^Expected an? ", "expected ", text)


def argument_problem(message: str) -> str:
    """jsonargparse's many-line error as one line: the dotted field, what was expected and
    the value given. A nested key (a ``class_path``'s ``init_args``) is joined through
    ``init_args`` (``model.init_args.num_clusters``); of a union's alternatives, the first
    that is not "None" is the one meant."""
    keys = re.findall(r'Parser key "([^"]+)"', message)
    lines = [line.strip() for line in message.splitlines() if line.strip()]
    meant = [line for line in lines if "NoneType" not in line and "Problem with" not in line]
    alternatives = [line.removeprefix("- ") for line in meant if line.startswith("- ")]
    expected = [line for line in alternatives + meant if line.startswith("Expected")]
    if not keys:
        return _plain(alternatives[0] if alternatives else lines[0])
    head = lines[0].split(":", 1)[1].strip() if ":" in lines[0] else ""
    reason = expected[0] if expected else head or lines[-1]
    given = [line.removeprefix("Given value:").strip() for line in lines if "Given value:" in line]
    if given and "Got value" not in reason:
        reason = f"{reason.rstrip('.')}, got {given[-1]}"
    return f"{'.init_args.'.join(keys)}: {_plain(reason)}"


class CheckedCLI(LightningCLI):
    """LightningCLI over any semloc task and :class:`GeoDataModule` whose configuration
    errors are one :class:`SemlocInputError` line.

    Values are checked where they are used first: the tasks and the datamodule check
    their hyper-parameter ranges when built (``check_fields``), the Trainer its own, and
    here the folders the fit will write are created before any training starts. ``predict``
    writes its descriptor stores into ``--out`` and prints their paths."""

    def _prepare_subcommand_parser(self, klass: type, subcommand: str, **kwargs: Any) -> Any:
        """LightningCLI's parser of ``subcommand``, with the store folder of ``predict``
        (LightningCLI has no public hook for an argument of one subcommand only)."""
        parser = super()._prepare_subcommand_parser(klass, subcommand, **kwargs)
        if subcommand == "predict":
            parser.add_argument(
                "--out",
                type=str,
                required=True,
                help="folder of the descriptor stores, one per traversal (as semloc extract)",
            )
            parser.set_defaults(return_predictions=False)  # written, not held
        return parser

    def parse_arguments(self, parser: Any, args: Any) -> None:
        try:
            super().parse_arguments(parser, args)
        except argparse.ArgumentError as exc:
            raise SemlocInputError(argument_problem(str(exc))) from None
        check_trainer_precision(vars(self.config[self.config["subcommand"]]["trainer"]))

    def instantiate_classes(self) -> None:
        try:
            super().instantiate_classes()
        except SemlocInputError:
            raise
        except MisconfigurationException as exc:  # the Trainer's own checks
            raise SemlocInputError(f"trainer: {' '.join(str(exc).split())}") from None
        except ValueError as exc:  # a task's or the datamodule's check, inside jsonargparse's
            raise SemlocInputError(argument_problem(str(exc))) from None
        _require_writable("trainer.default_root_dir", self.trainer.default_root_dir)
        if self.trainer.logger is not None and self.trainer.logger.save_dir is not None:
            _require_writable("trainer.logger.save_dir", self.trainer.logger.save_dir)
        if self.subcommand == "predict":
            out = self.config.predict.out
            _require_writable("out", out)
            self.store_writer = DescriptorPredictionWriter(out)
            self.trainer.callbacks.append(self.store_writer)  # type: ignore[attr-defined]

    def after_predict(self) -> None:
        """Print the stores written, one path a line, as ``semloc extract`` does."""
        for store in self.store_writer.stores:
            print(store)


def check_trainer_precision(trainer: dict[str, Any]) -> None:
    """A bf16 ``trainer.precision`` (``bf16-mixed``, ``bf16-true``) for a CPU run is refused
    where the CPU has no native bf16 (:func:`semloc.hardware.require_native_bf16`)."""
    precision = str(trainer.get("precision") or "")
    on_cpu = trainer.get("accelerator") == "cpu" or not torch.cuda.is_available()
    if "bf16" in precision and on_cpu:
        require_native_bf16(f"trainer.precision {precision}")


def _require_writable(field: str, folder: str | os.PathLike) -> None:
    """Create ``folder`` (and its parents) now, or refuse it by field: an unwritable log
    folder found after the first epoch loses that epoch."""
    path = Path(folder)
    try:
        path.mkdir(parents=True, exist_ok=True)
        writable = os.access(path, os.W_OK | os.X_OK)
    except OSError as exc:
        raise SemlocInputError(f"{field}: {path}: cannot be created ({exc.strerror})") from None
    if not writable:
        raise SemlocInputError(f"{field}: {path}: not writable")


class _Parsed(Exception):
    """Raised by :class:`_ParseOnlyCLI` once the arguments are parsed."""


TRAINER_RANGES = {
    "max_epochs": optional(integer(-1)),
    "min_epochs": optional(integer(0)),
    "max_steps": integer(-1),
    "check_val_every_n_epoch": optional(integer(1)),
}
"""The ranges the Trainer itself enforces when it is built (``-1``: no limit), checked by a
dry parse so that a pipeline refuses a bad stage before its first stage runs."""


class _ParseOnlyCLI(CheckedCLI):
    """Parses and validates the arguments, then stops: nothing is built or trained."""

    def parse_arguments(self, parser: Any, args: Any) -> None:
        super().parse_arguments(parser, args)
        trainer = self.config[self.config["subcommand"]]["trainer"]
        check_fields(vars(trainer), TRAINER_RANGES, prefix="trainer.")
        raise _Parsed


def cli(args: Sequence[str] | None, parse_only: bool = False, **kwargs: Any) -> CheckedCLI:
    """:class:`CheckedCLI` over any task (``model.class_path``) and the shared datamodule;
    ``args`` None reads the command line, given ``args`` are read alone (not the command
    line of whatever runs them, such as ``semloc pipeline``). ``parse_only`` stops once
    the arguments are parsed and valid (see :func:`check_arguments`)."""
    command_line = sys.argv
    if args is not None:  # LightningCLI warns when sys.argv has arguments too
        sys.argv = sys.argv[:1]
    try:
        return (_ParseOnlyCLI if parse_only else CheckedCLI)(
            L.LightningModule,
            GeoDataModule,
            subclass_mode_model=True,
            auto_configure_optimizers=False,
            parser_kwargs=PARSER_KWARGS,
            args=None if args is None else list(args),
            **kwargs,
        )
    finally:
        sys.argv = command_line


def check_arguments(args: Sequence[str]) -> None:
    """Parse a Lightning command line (``fit --config ... --trainer.x=...``, configs with a
    ``base`` already expanded) as :func:`cli` would, building and training nothing; raise
    :class:`SemlocInputError` naming the first bad field."""
    try:
        cli(args, parse_only=True)
    except _Parsed:
        return
