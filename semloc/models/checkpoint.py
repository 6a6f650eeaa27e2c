"""Reading Lightning checkpoints safely: tensors and plain values only, no pickled code.

Shared by the export of zoo bundles and by a student initialised from its teacher, so
that no checkpoint a user points semloc at can run code when it is read.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import torch

from semloc.errors import SemlocInputError, require_file


def read_checkpoint(path: Path) -> dict[str, Any]:
    """A Lightning checkpoint read without unpickling code (``weights_only=True``)."""
    require_file(path, "checkpoint")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, EOFError, ValueError, OSError) as exc:
        reason = " ".join(str(exc).split())[:200]
        raise SemlocInputError(f"{path}: not a readable checkpoint ({reason})") from None
    if not isinstance(saved, dict) or "state_dict" not in saved:
        raise SemlocInputError(f"{path}: not a Lightning checkpoint (no state_dict)")
    return saved
