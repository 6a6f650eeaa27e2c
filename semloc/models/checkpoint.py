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


def read_checkpoint(path: Path, mmap: bool = False) -> dict[str, Any]:
    """A Lightning checkpoint read without unpickling code (``weights_only=True``); ``mmap``
    maps the tensors instead of reading them (for a caller that needs only the
    hyper-parameters). Anything else — a text file, a pickle of other objects, a truncated
    file — is one line naming ``path``."""
    require_file(path, "checkpoint")
    try:
        saved = torch.load(path, map_location="cpu", mmap=mmap, weights_only=True)
    except pickle.UnpicklingError:
        raise SemlocInputError(
            f"{path}: not a checkpoint of tensors and plain values (a pickle of other "
            "objects, or not a torch file); not unpickled"
        ) from None
    except Exception as exc:  # noqa: BLE001 - garbage makes the unpickler raise anything
        # (text starting with 'h' or 'g' is a memo lookup: KeyError; others IndexError, ...)
        reason = " ".join(f"{type(exc).__name__}: {exc}".split())[:200]
        raise SemlocInputError(f"{path}: not a readable checkpoint ({reason})") from None
    if not isinstance(saved, dict) or "state_dict" not in saved:
        raise SemlocInputError(f"{path}: not a Lightning checkpoint (no state_dict)")
    return saved
