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
    """Hide Lightning's info lines and warnings unless verbose (idempotent)."""
    if _verbose:
        return
    for name in LIGHTNING_LOGGERS:
        logging.getLogger(name).setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", module=_LIGHTNING_MODULES)
