"""Paired query / reference folders without a ground-truth file (Nordland, Gardens Point, ...).

Layout::

    <root>/query/*.jpg    query i
    <root>/ref/*.jpg      reference i: the same place as query i

and no ``ground_truth.csv`` (with one, the folder is a ``vprbench`` set). Each folder's
images are sorted by name and query i is paired with reference i: both folders must
hold the same number of images and, with ``match="name"`` (the default), the same
file names (stems; the extensions may differ); ``match="order"`` pairs by position
alone (names such as ``q_0001.jpg`` / ``db_0001.jpg``). The ground truth is explicit:
the positives of query i are the references i - ``tolerance`` .. i + ``tolerance``
(clipped to the folder; ``tolerance=0``: reference i only), for sequences whose
neighbouring frames still show the place. There are no positions (lat/lon NaN);
traversals are ``ref`` (database) and ``query``, as for ``vprbench``.
"""

from __future__ import annotations

from pathlib import Path

from semloc.data.readers.common import explicit_positives_table, list_images, require_dataset_dir
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError

MATCHES = ("name", "order")


def read_paired_folders(root: str | Path, tolerance: int = 0, match: str = "name") -> GeoImageTable:
    """Read ``query/`` + ``ref/`` paired by sorted order, positives ref i-tolerance..i+tolerance."""
    root = require_dataset_dir(root)
    if isinstance(tolerance, bool) or not isinstance(tolerance, int) or tolerance < 0:
        raise SemlocInputError(f"tolerance must be an integer >= 0 (frames), got {tolerance!r}")
    if match not in MATCHES:
        raise SemlocInputError(f"match must be one of {', '.join(MATCHES)}, got {match!r}")
    queries, refs = list_images(root / "query"), list_images(root / "ref")
    if len(queries) != len(refs):
        raise SemlocInputError(
            f"{root}: query/ holds {len(queries)} images but ref/ holds {len(refs)}; "
            "paired folders need one reference per query"
        )
    if match == "name":
        for q, r in zip(queries, refs, strict=True):
            if q.stem != r.stem:
                raise SemlocInputError(
                    f"{root}: query/{q.name} has no same-named reference (ref/{r.name} at its "
                    "position); pass match='order' to pair by sorted order"
                )
    n = len(refs)
    positives = {i: range(max(0, i - tolerance), min(n, i + tolerance + 1)) for i in range(n)}
    return explicit_positives_table(root, queries, refs, positives)
