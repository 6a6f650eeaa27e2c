"""``semloc fit|validate|test|predict``: Lightning's own CLI over any semloc task.

``semloc predict --config <fit config> --ckpt_path C --out DIR`` writes one descriptor
store per traversal of ``data.root``, in the format of ``semloc extract``
(:class:`~semloc.callbacks.prediction_writer.DescriptorPredictionWriter`).

Its own module so that the command line (:mod:`semloc.cli`) and the pipeline's training
stages (:mod:`semloc.pipeline.fit_stages`) both import it without importing each other.

A fit config may start with ``base: <path>`` (or a list of paths), relative to the config
itself: the shared blocks of ``configs/trainer/``. Before LightningCLI sees the command
line, such a ``--config`` becomes one ``--config`` per base, then one with the config's
own content (``base`` removed), so that LightningCLI merges them exactly as it merges
repeated ``--config`` arguments: later ones override earlier ones, a list (such as
``trainer.callbacks``) is replaced, not merged.

Signals: during a fit, Lightning swallows SIGTERM (the fit stops and the command exits 0,
as if it had finished) and turns SIGINT into exit code 1. Here every fit gets
:class:`~semloc.callbacks.interrupt.InterruptCheckpoint`: either signal ends the batch,
saves a resumable ``last.ckpt`` and raises :class:`Interrupted` (exit code 143 / 130).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from semloc.errors import SemlocInputError

LIGHTNING_COMMANDS = ("fit", "validate", "test", "predict")
BASE_KEY = "base"
_CONFIG_OPTIONS = ("-c", "--config")


class _QuotedDumper(yaml.SafeDumper):
    """Dumps every string quoted, so that jsonargparse's YAML loader reads back exactly the
    values that it loaded from the file (no string turns into a number, a bool or null)."""


_QuotedDumper.add_representer(
    str, lambda dumper, text: dumper.represent_scalar("tag:yaml.org,2002:str", text, style='"')
)


def _read_config(path: Path) -> Any:
    """The YAML of ``path`` read with the loader LightningCLI itself uses (jsonargparse's,
    which e.g. reads ``1e-4`` as a float), so the values passed on are the ones it would see."""
    from jsonargparse import get_loader

    try:
        return get_loader("yaml")(path.read_text())
    except yaml.YAMLError as exc:
        detail = " ".join(str(exc).split())
        raise SemlocInputError(f"{path}: cannot be read, not valid YAML ({detail})") from None


def _base_paths(path: Path, content: dict) -> list[Path]:
    """The files named by the ``base`` of ``path`` (already read as ``content``), resolved
    from the folder of ``path``."""
    base = content[BASE_KEY]
    names = [base] if isinstance(base, str) else base
    if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
        raise SemlocInputError(
            f"{path}: {BASE_KEY}: expected a path or a list of paths, got {base!r}"
        )
    paths = [(path.parent / name).resolve() for name in names]
    for name, base_path in zip(names, paths, strict=True):
        if not base_path.is_file():
            raise SemlocInputError(f"{path}: {BASE_KEY}: {name} not found ({base_path})")
    return paths


def _config_chain(path: Path, seen: tuple[Path, ...] = ()) -> list[tuple[Path, dict | None]]:
    """The configs that ``--config path`` stands for, in the order LightningCLI must merge
    them: each base's chain, then ``path`` itself. A config without ``base`` comes with
    content None (passed on as its file); one with a base comes with its content minus
    ``base`` (passed on as a string)."""
    resolved = path.resolve()
    if resolved in seen:
        cycle = " -> ".join(str(p) for p in (*seen[seen.index(resolved) :], resolved))
        raise SemlocInputError(f"{seen[-1]}: {BASE_KEY}: configs form a cycle ({cycle})")
    content = _read_config(path)
    if not isinstance(content, dict) or BASE_KEY not in content:
        return [(path, None)]
    chain = []
    for base_path in _base_paths(path, content):
        chain += _config_chain(base_path, (*seen, resolved))
    own = {key: value for key, value in content.items() if key != BASE_KEY}
    return [*chain, (path, own)]


def config_files(path: str | Path) -> list[Path]:
    """Every file that ``--config path`` makes LightningCLI read, its bases (recursively)
    first, ``path`` last: what a cache of the fit's result must depend on."""
    return [file for file, _ in _config_chain(Path(path))]


def expand_config_arguments(argv: Sequence[str]) -> list[str]:
    """``argv`` with each ``--config X`` (``--config=X``, ``-c X``) whose file has a ``base``
    replaced by ``--config BASE ... --config <X without base, as a YAML string>``.

    Values that are not files (config strings, missing paths) are left to LightningCLI.
    Raises :class:`SemlocInputError` (naming the file and ``base``) for a base that is
    missing, not a path or a list of paths, not valid YAML, or part of a cycle."""
    out: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        arg = args[i]
        if arg in _CONFIG_OPTIONS and i + 1 < len(args):
            value, i = args[i + 1], i + 2
        elif arg.startswith("--config="):
            value, i = arg.removeprefix("--config="), i + 1
        else:
            out.append(arg)
            i += 1
            continue
        if not Path(value).is_file():
            out += ["--config", value]
            continue
        for file, own in _config_chain(Path(value)):
            out += ["--config", str(file) if own is None else _as_string(own)]
    return out


def _as_string(content: dict) -> str:
    """``content`` as a one-line YAML mapping, a config string that jsonargparse accepts
    wherever it accepts a config file."""
    return yaml.dump(
        content, Dumper=_QuotedDumper, default_flow_style=True, sort_keys=False, width=2**31
    ).strip()


def run_lightning_cli(argv: Sequence[str] | None) -> None:
    """Run LightningCLI with any task (``model.class_path``) and the shared
    :class:`~semloc.data.datamodule.GeoDataModule`; ``argv`` None reads the command line.
    Configs with a ``base`` are expanded first (:func:`expand_config_arguments`). A bad
    key, type or value is one :class:`SemlocInputError` line naming the field
    (:class:`~semloc.fit.checked_cli.CheckedCLI`); ``--help`` prints the usage.

    Lightning's info lines, warnings and model summary are shown only when verbose
    (:mod:`semloc.verbosity`).

    Every trainer gets an :class:`~semloc.callbacks.interrupt.InterruptCheckpoint` (a
    persistent callback, whatever the config's ``trainer.callbacks``): a SIGTERM or
    SIGINT while a fit trains raises :class:`Interrupted` once the batch is done and
    ``last.ckpt`` saved, never a normal return."""
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    from semloc import verbosity
    from semloc.callbacks.interrupt import InterruptCheckpoint
    from semloc.fit.checked_cli import cli

    verbosity.apply()  # Lightning, now imported, has set its loggers to INFO

    command_line = sys.argv
    args = None if argv is None else expand_config_arguments(argv)
    if argv is None:  # LightningCLI then reads sys.argv (it warns when also given args)
        sys.argv = [command_line[0], *expand_config_arguments(command_line[1:])]
    stopper = InterruptCheckpoint()
    try:
        cli(
            args,
            save_config_kwargs={"overwrite": True},
            # the model summary table only when verbose; a config's own setting wins
            trainer_defaults={
                "callbacks": [stopper],
                "enable_model_summary": verbosity.is_verbose(),
            },
        )
    except SIGTERMException:  # a SystemExit without code: Lightning's stop, not an exit 0
        raise stopper.interrupted() from None
    finally:
        sys.argv = command_line
        stopper.restore_signals()
    if stopper.signum is not None:  # came as the fit was ending: done, but stop as asked
        raise stopper.interrupted()
