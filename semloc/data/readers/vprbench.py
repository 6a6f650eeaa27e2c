"""VPR-Bench style place-recognition sets without GPS (e.g. SPEDTest, Corridor).

Layout::

    <root>/query/*.jpg           query images
    <root>/ref/*.jpg             reference (database) images
    <root>/ground_truth.csv      header ``query_index,positive_ref_indices``; one row per
                                 query: its index, then the space-separated indices of
                                 the reference images that count as correct

An index is the image's position in its folder's file list sorted by name (so
``query/0000.jpg`` is query 0). There are no positions: ``lat``/``lon`` are NaN and
the ground truth is the table's explicit ``positives`` {query path: [ref paths]}; a
query without a row has no positive.
"""

from __future__ import annotations

import csv
from pathlib import Path

from semloc.data.readers.common import (
    explicit_positives_table,
    list_images,
    require_dataset_dir,
)
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError

GROUND_TRUTH = "ground_truth.csv"
HEADER = ["query_index", "positive_ref_indices"]


def _parse_index(text: str, limit: int, gt: Path, line: int, what: str) -> int:
    try:
        i = int(text)
    except ValueError:
        raise SemlocInputError(f"{gt}:{line}: {what} {text!r} is not an integer") from None
    if not 0 <= i < limit:
        raise SemlocInputError(f"{gt}:{line}: {what} {i} out of range (0..{limit - 1})")
    return i


def read_ground_truth(gt: Path, n_query: int, n_ref: int) -> dict[int, list[int]]:
    """``{query index: [ref indices]}`` from a ``ground_truth.csv``, every index checked.
    The file is UTF-8, with or without the byte-order mark spreadsheet programs write;
    any other encoding is one line naming it."""
    if not gt.is_file():
        raise SemlocInputError(f"{gt}: ground-truth file not found")
    try:
        with gt.open(newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise SemlocInputError(f"{gt}: not a readable UTF-8 CSV file ({exc})") from None
    if not rows or [c.strip() for c in rows[0]] != HEADER:
        raise SemlocInputError(f"{gt}: expected the header {','.join(HEADER)}")
    out: dict[int, list[int]] = {}
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != 2:
            raise SemlocInputError(f"{gt}:{line}: expected 2 fields, got {len(row)}")
        q = _parse_index(row[0].strip(), n_query, gt, line, "query index")
        if q in out:
            raise SemlocInputError(f"{gt}:{line}: duplicate query index {q}")
        out[q] = [_parse_index(r, n_ref, gt, line, "reference index") for r in row[1].split()]
    return out


def read_vprbench(root: str | Path) -> GeoImageTable:
    """Read a ``query/`` + ``ref/`` + ``ground_truth.csv`` folder into a table with positives."""
    root = require_dataset_dir(root)
    queries = list_images(root / "query")
    refs = list_images(root / "ref")
    gt = read_ground_truth(root / GROUND_TRUTH, len(queries), len(refs))
    return explicit_positives_table(root, queries, refs, gt)
