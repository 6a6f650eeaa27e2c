"""The rows of a localizer's map that a query's answer needs (path, lat, lon), read
without pandas.

A localizer bundle's ``map/manifest.csv`` is a :class:`~semloc.data.table.GeoImageTable`
manifest. Loading it as one imports pandas, 0.2-0.3 s of a ``semloc localize`` cold
start on this CPU (``benchmarks/results/cold_start.json``), while an answer needs only
each map image's path and position. :class:`MapRows` reads those three columns with the
csv module, and builds the whole table only when something asks for it (evaluation,
export: :meth:`MapRows.table`). Every row's position is checked as the table checks it
(:func:`semloc.geo.invalid_positions`), and unlike a dataset's table a map has no row
without one: the position of a map image is a localizer's answer.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from semloc.errors import SemlocInputError
from semloc.geo import POSITION_RANGE, invalid_positions

if TYPE_CHECKING:
    from semloc.data.table import GeoImageTable

COLUMNS = ("path", "lat", "lon")


@dataclass
class MapRows:
    """Path and WGS84 position of every map image, in the map's row order.

    ``manifest`` is the file they were read from (``None`` for rows taken from a table
    in memory, which is then kept as :meth:`table`).
    """

    paths: list[str]
    lat: np.ndarray
    lon: np.ndarray
    manifest: Path | None = None
    _table: GeoImageTable | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        """Refuse a row without a position (NaN, infinite, out of range), naming its file:
        a localizer would answer it as where a query was taken."""
        bad = invalid_positions(self.lat, self.lon)
        if bad.any():
            i = int(np.argmax(bad))
            table = self._table
            where = self.manifest or (table.source if table is not None else "map rows")
            raise SemlocInputError(
                f"{where}: row {i} ({self.paths[i]!r}) has position ({self.lat[i]}, "
                f"{self.lon[i]}): a localizer's map needs {POSITION_RANGE} for every image"
            )

    def __len__(self) -> int:
        return len(self.paths)

    @classmethod
    def of(cls, table: GeoImageTable) -> MapRows:
        """The rows of a table in memory."""
        latlon = table.latlon()
        return cls(table.paths(), latlon[:, 0], latlon[:, 1], None, table)

    @classmethod
    def read(cls, manifest: Path) -> MapRows:
        """``path``, ``lat`` and ``lon`` of a manifest written by ``GeoImageTable.save``
        (an empty position is NaN, as the table reads it, and refused); a one-line error
        naming the file otherwise. A UTF-8 byte-order mark is skipped, as pandas skips it."""
        try:
            with manifest.open(newline="", encoding="utf-8-sig") as handle:
                reader = csv.DictReader(handle)
                missing = [c for c in COLUMNS if c not in (reader.fieldnames or ())]
                if missing:
                    raise SemlocInputError(f"{manifest}: missing column(s) {', '.join(missing)}")
                rows = [(row["path"], row["lat"], row["lon"]) for row in reader]
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise SemlocInputError(f"{manifest}: not a readable CSV manifest ({exc})") from None
        if not rows:
            raise SemlocInputError(f"{manifest}: no images (empty table)")
        paths = [path for path, _, _ in rows]
        lat = np.array([_degrees(v, manifest, "lat", i) for i, (_, v, _) in enumerate(rows)])
        lon = np.array([_degrees(v, manifest, "lon", i) for i, (_, _, v) in enumerate(rows)])
        return cls(paths, lat, lon, manifest)

    def table(self) -> GeoImageTable:
        """The whole map table (read from ``manifest`` on first use, then kept)."""
        if self._table is None:
            from semloc.data.table import GeoImageTable

            assert self.manifest is not None, "rows without a manifest keep their table"
            self._table = GeoImageTable.load(self.manifest, check_files=False)
        return self._table


def _degrees(value: str, manifest: Path, column: str, row: int) -> float:
    """A coordinate of the manifest, NaN when empty."""
    if value.strip() == "":
        return math.nan
    try:
        return float(value)
    except ValueError:
        raise SemlocInputError(
            f"{manifest}: field {column!r} is not a number in row {row} ({value!r})"
        ) from None
