"""User-facing errors.

Anything raised as :class:`SemlocInputError` is a problem with what the user gave
(a path, a field, a value), not a bug: the CLI prints its one-line message to
stderr and exits with code 2, without a traceback.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any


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


# ------------------------------------------------------------------ value checks
Check = tuple[Callable[[Any], bool], str]
"""A check of one value: a test, and what the test expects (for the one-line error)."""


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def integer(low: int, high: int | None = None) -> Check:
    """An integer (not a float, not a boolean) in ``[low, high]``, or ``>= low``."""
    expected = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]"
    return (lambda v: _is_int(v) and v >= low and (high is None or v <= high)), expected


def number(low: float, high: float) -> Check:
    """A finite integer or float in ``[low, high]`` (NaN fails)."""

    def ok(value: Any) -> bool:
        is_number = _is_int(value) or isinstance(value, float)
        return is_number and math.isfinite(value) and low <= value <= high

    return ok, f"a number in [{low}, {high}]"


def _finite(value: Any) -> bool:
    return (_is_int(value) or isinstance(value, float)) and math.isfinite(value)


FINITE_POSITIVE: Check = (lambda v: _finite(v) and v > 0, "a finite number > 0")
FINITE_NON_NEGATIVE: Check = (lambda v: _finite(v) and v >= 0, "a finite number >= 0")
BOOLEAN: Check = (lambda v: isinstance(v, bool), "true or false")
TEXT: Check = (lambda v: isinstance(v, str) and bool(v), "a non-empty string")


def one_of(*choices: Any) -> Check:
    """One of ``choices``, of the same type (``true`` is not ``1``)."""
    return (
        (lambda v: any(type(v) is type(c) and v == c for c in choices)),
        f"one of {', '.join(repr(c) for c in choices)}",
    )


def list_of(item: Check, length: int | None = None) -> Check:
    """A list (or tuple) of ``length`` values (any non-empty length when None), each
    passing ``item``."""
    ok, expected = item

    def fits(value: Any) -> bool:
        if not isinstance(value, list | tuple) or not value:
            return False
        return (length is None or len(value) == length) and all(ok(v) for v in value)

    size = "a non-empty list" if length is None else f"a list of {length} values"
    return fits, f"{size}, each {expected}"


def either(first: Check, second: Check) -> Check:
    """A value passing ``first`` or ``second``."""
    (ok1, expected1), (ok2, expected2) = first, second
    return (lambda v: ok1(v) or ok2(v)), f"{expected1}, or {expected2}"


def optional(check: Check) -> Check:
    """``check``, or null (or absent)."""
    ok, expected = check
    return (lambda v: v is None or ok(v)), f"null or {expected}"


IMAGE_SIDES = (16, 4096)
"""Bounds of each side (pixels) of a network's input image, in training and in bundles."""
IMAGE_SIZE: Check = list_of(integer(*IMAGE_SIDES), 2)


def field_value(spec: Mapping[str, Any], dotted: str) -> Any:
    """The value at ``dotted`` (``"input.image_size"``) in nested mappings; None if absent."""
    value: Any = spec
    for key in dotted.split("."):
        value = value.get(key) if isinstance(value, Mapping) else None
    return value


def check_fields(
    spec: Mapping[str, Any], checks: Mapping[str, Check], where: object = None, prefix: str = ""
) -> None:
    """Refuse the first field of ``checks`` (dotted names) whose value fails its check, in
    one line naming ``where`` (a file, if any), the field (after ``prefix``), what was
    expected and what was found: what a value the types let through but nothing can use
    (a batch of 0, a negative cluster count, NaN) would otherwise become, a traceback or a
    huge allocation."""
    for dotted, (ok, expected) in checks.items():
        value = field_value(spec, dotted)
        if not ok(value):
            place = f"{where}: " if where is not None else ""
            raise SemlocInputError(f"{place}{prefix}{dotted}: expected {expected}, got {value!r}")
