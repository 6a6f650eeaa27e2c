"""One training stage = one ``semloc fit`` of an ordinary config, in the stage's folder.

The pipeline adds only what ties the fit to the run: the data folder, where the
TensorBoard logs and checkpoints go (``<stage>/tb/version_0/checkpoints``, a fixed
place so that an interrupted fit resumes from its ``last.ckpt``), and the config's
own ``overrides``, all as LightningCLI's dotted arguments.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from semloc.errors import SemlocInputError
from semloc.training.lightning_cli import run_lightning_cli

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


def fit(section: Mapping[str, Any], folder: Path, overrides: Mapping[str, Any]) -> Path:
    """``semloc fit`` of ``section["config"]`` (each file a ``--config``, later ones winning)
    with its overrides and ``overrides``; resumes from the stage's ``last.ckpt`` when one
    exists. Returns the best checkpoint."""
    placement = {
        "trainer": {
            "default_root_dir": str(folder),
            "logger": {"init_args": {"save_dir": str(folder), "name": LOG_NAME, "version": 0}},
        }
    }
    config = section["config"]
    configs = [config] if isinstance(config, str) else list(config)
    extra = [
        *dotted_arguments(section["overrides"]),
        *dotted_arguments(overrides),
        *dotted_arguments(placement),
    ]
    last = checkpoint_dir(folder) / "last.ckpt"
    if last.is_file():
        extra.append(f"--ckpt_path={last}")
    args = ["fit", *(arg for path in configs for arg in ("--config", path)), *extra]
    argv, sys.argv = sys.argv, sys.argv[:1]  # LightningCLI reads args only, not `semloc pipeline`
    try:
        run_lightning_cli(args)
    except SystemExit as exc:  # LightningCLI exits on bad arguments
        if exc.code not in (0, None):
            raise SemlocInputError(
                f"{' + '.join(configs)}: semloc fit stopped with exit code {exc.code} "
                f"(arguments: {' '.join(extra)})"
            ) from None
    finally:
        sys.argv = argv
    return best_checkpoint(folder)
