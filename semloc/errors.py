"""User-facing errors.

Anything raised as :class:`SemlocInputError` is a problem with what the user gave
(a path, a field, a value), not a bug: the CLI prints its one-line message to
stderr and exits with code 2, without a traceback.
"""

from __future__ import annotations


class SemlocInputError(ValueError):
    """Bad user input: the message names the file/field and what was expected."""


def require_file(path, what: str = "file") -> None:
    """Raise :class:`SemlocInputError` unless ``path`` is an existing file."""
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        raise SemlocInputError(f"{p}: {what} not found")


def require_dir(path, what: str = "folder") -> None:
    """Raise :class:`SemlocInputError` unless ``path`` is an existing directory."""
    from pathlib import Path

    p = Path(path)
    if not p.is_dir():
        raise SemlocInputError(f"{p}: {what} not found (expected a directory)")
