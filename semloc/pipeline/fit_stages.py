"""One training stage = one ``semloc fit`` of an ordinary config, in the stage's folder.

The pipeline adds only what ties the fit to the run: the data folder, where the
TensorBoard logs and checkpoints go (``<stage>/tb/version_0/checkpoints``, a fixed
place so that an interrupted fit resumes from its ``last.ckpt``), and the config's
own ``overrides``, all as LightningCLI's dotted arguments.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from semloc.errors import SemlocInputError
from semloc.fit.lightning_cli import run_lightning_cli

LOG_NAME = "tb"


def dotted_arguments(overrides: Mapping[str, Any], prefix: str = "") -> list[str]:
    """``{"trainer": {"max_epochs": 2}}`` -> ``["--trainer.max_epochs=2"]`` (JSON values)."""
    args = []
    for key, value in overrides.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            args += dotted_arguments(value, prefix=f"{name}.")
        else:
            text = value if isinstance(value, str) else json.dumps(value)
            args.append(f"--{name}={text}")
    return args


def checkpoint_dir(folder: Path) -> Path:
    """Where the fit of a stage in ``folder`` writes its checkpoints."""
    return folder / LOG_NAME / "version_0" / "checkpoints"


def best_checkpoint(folder: Path) -> Path:
    """The fit's ``best-*.ckpt`` (the newest if several), else its ``last.ckpt``."""
    ckpts = checkpoint_dir(folder)
    best = sorted(ckpts.glob("best-*.ckpt"), key=lambda p: p.stat().st_mtime)
    if best:
        return best[-1]
    last = ckpts / "last.ckpt"
    if not last.is_file():
        raise SemlocInputError(f"{ckpts}: the fit wrote no checkpoint")
    return last


def fit_arguments(
    section: Mapping[str, Any], folder: Path, overrides: Mapping[str, Any]
) -> list[str]:
    """The ``semloc fit`` command line of a training section run in ``folder``: each of
    ``section["config"]`` a ``--config`` (later ones winning), then the section's
    overrides, ``overrides`` and the log/checkpoint placement as dotted arguments."""
    placement = {
        "trainer": {
            "default_root_dir": str(folder),
            "logger": {"init_args": {"save_dir": str(folder), "name": LOG_NAME, "version": 0}},
        }
    }
    extra = [
        *dotted_arguments(section["overrides"]),
        *dotted_arguments(overrides),
        *dotted_arguments(placement),
    ]
    return ["fit", *(arg for path in _configs(section) for arg in ("--config", path)), *extra]


def _configs(section: Mapping[str, Any]) -> list[str]:
    config = section["config"]
    return [config] if isinstance(config, str) else list(config)


def check_section(name: str, section: Mapping[str, Any], folder: Path) -> None:
    """Parse the fit of training section ``name`` as its stage will run it (LightningCLI's
    own checks of every key and type, nothing built); one line naming ``name`` and the
    field otherwise. ``folder`` stands for the data folder the stage will set."""
    from semloc.fit.checked_cli import check_arguments
    from semloc.fit.lightning_cli import expand_config_arguments

    args = fit_arguments(section, folder, {"data": {"root": str(folder)}})
    try:
        check_arguments(expand_config_arguments(args))
    except SemlocInputError as exc:
        raise SemlocInputError(f"{name} ({' + '.join(_configs(section))}): {exc}") from None


def fit(section: Mapping[str, Any], folder: Path, overrides: Mapping[str, Any]) -> Path:
    """``semloc fit`` of ``section`` (:func:`fit_arguments`) with ``overrides``; resumes
    from the stage's ``last.ckpt`` when one exists. Returns the best checkpoint."""
    args = fit_arguments(section, folder, overrides)
    last = checkpoint_dir(folder) / "last.ckpt"
    if last.is_file():
        args.append(f"--ckpt_path={last}")
    try:
        run_lightning_cli(args)
    except SemlocInputError as exc:
        raise SemlocInputError(f"{' + '.join(_configs(section))}: {exc}") from None
    return best_checkpoint(folder)
