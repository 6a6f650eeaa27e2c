"""What a user sees by default: semloc's own progress bars and one-line results.

Third-party libraries print lines a user cannot act on: Lightning's hardware report,
seed line, model summary, cloud-logger tips and deprecation / "module in eval mode"
warnings. They are hidden unless ``semloc --verbose`` (or ``SEMLOC_LOG=debug``) asks
for them. Errors and semloc's own warnings are never hidden.

Lightning sets its package loggers to INFO when it is imported, which happens lazily
(``semloc --help`` and ``semloc localize`` never import it), so :func:`apply` is called
again where a fit starts (:func:`semloc.fit.lightning_cli.run_lightning_cli`).
"""

from __future__ import annotations

import logging
import os
import warnings
from typing import cast

ENV = "SEMLOC_LOG"
LIGHTNING_LOGGERS = ("lightning.pytorch", "lightning.fabric", "lightning")
_LIGHTNING_MODULES = r"lightning(\.|$)"

_verbose = False


def set_verbose(verbose: bool) -> None:
    """Show third-party output when ``verbose`` or ``SEMLOC_LOG=debug``; then :func:`apply`."""
    global _verbose
    _verbose = verbose or os.environ.get(ENV, "").strip().lower() == "debug"
    apply()


def is_verbose() -> bool:
    """Whether third-party output is shown."""
    return _verbose


def apply() -> None:
    """Hide Lightning's info lines and warnings unless verbose; when verbose, show them at
    the level Lightning itself sets on import (INFO). Idempotent."""
    level = logging.INFO if _verbose else logging.WARNING
    for name in LIGHTNING_LOGGERS:
        logging.getLogger(name).setLevel(level)
    filters = cast(list, warnings.filters)  # a list, typed as a sequence
    ours = [f for f in filters if getattr(f[3], "pattern", f[3]) == _LIGHTNING_MODULES]
    if _verbose:
        for entry in ours:
            filters.remove(entry)
    elif not ours:
        warnings.filterwarnings("ignore", module=_LIGHTNING_MODULES)
