"""Plain CSV manifest: the simplest way to bring any geo-tagged image collection in.

One row per image with the columns ``path, lat, lon, traversal, role`` and optionally
``timestamp, condition, heading, frame, label_path, split`` (see
:mod:`semloc.data.table`). ``lat``/``lon`` are WGS84 degrees; ``role`` is ``database``
or ``query``. Relative paths are taken relative to the CSV's folder, or to ``root``
when given; absolute paths are kept. A ``positives.json`` beside the CSV (query path ->
database paths), as written by :meth:`GeoImageTable.save`, is read too.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError

REQUIRED = ("path", "lat", "lon", "traversal", "role")


def read_csv_manifest(
    csv_path: str | Path, root: str | Path | None = None, check_files: bool = True
) -> GeoImageTable:
    """Read a CSV manifest into a validated :class:`GeoImageTable`.

    Raises :class:`SemlocInputError` naming the file when it is missing, unreadable or
    lacks a required column, and (with ``check_files``) when an image does not exist;
    the table's own checks name the offending rows (NaN or out-of-range coordinates,
    duplicate paths, unknown roles).
    """
    csv_path = Path(csv_path)
    if csv_path.is_dir():
        raise SemlocInputError(f"{csv_path}: expected a CSV file, got a folder")
    if not csv_path.is_file():
        raise SemlocInputError(f"{csv_path}: CSV manifest not found")
    try:
        header = pd.read_csv(csv_path, nrows=0).columns
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise SemlocInputError(f"{csv_path}: not a readable CSV file ({exc})") from None
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise SemlocInputError(
            f"{csv_path}: missing column(s) {', '.join(missing)} (required: {', '.join(REQUIRED)})"
        )
    return GeoImageTable.load(csv_path, root=root, check_files=check_files)
