"""GSV-Cities (Ali-bey et al., Neurocomputing 2022): Google Street View images of ~67k places.

Layout::

    <root>/Dataframes/<city>.csv   place_id, year, month, northdeg, city_id, lat, lon, panoid
    <root>/Images/<city>/<city_id>_<place_id:07d>_<year:04d>_<month:02d>_<northdeg:03d>
                         _<lat>_<lon>_<panoid>.jpg                        (one name)

One CSV row per image; its file name is built from the row as GSV-Cities' own loader
does (``lat``/``lon`` printed as Python prints the float). GSV-Cities is a training set
of places (several images of each place, years apart; places at least 100 m apart),
without a database/query split. The mapping: traversal = the city (CSV stem); for
each place the earliest image (by year, month; ties in CSV order) is ``database``,
its other images are ``query`` (so every query has its place in the database);
``heading`` = ``northdeg`` (degrees from north), ``timestamp`` = ``YYYY-MM``, and the
extra column ``place_id`` keeps the place label for place-based batching. Rows are
ordered by place, then date. ``cities`` restricts the cities read.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from semloc.data.readers.common import (
    csv_numbers,
    read_csv_strings,
    relative_posix,
    require_dataset_dir,
    select_names,
)
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError

COLUMNS = ("place_id", "year", "month", "northdeg", "city_id", "lat", "lon", "panoid")


def _city_records(root: Path, csv_path: Path) -> list[dict]:
    city = csv_path.stem
    df = read_csv_strings(csv_path, COLUMNS)
    place, year, month, north = (
        csv_numbers(df, c, csv_path, integer=True)
        for c in ("place_id", "year", "month", "northdeg")
    )
    lat, lon = csv_numbers(df, "lat", csv_path), csv_numbers(df, "lon", csv_path)
    bad = (month < 1) | (month > 12)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise SemlocInputError(f"{csv_path}:{i + 2}: field 'month' must be 1..12, got {month[i]}")
    order = np.lexsort((np.arange(len(df)), month, year, place))  # last key sorts first
    first_of_place = np.r_[True, place[order][1:] != place[order][:-1]]
    records = []
    for i, is_first in zip(order, first_of_place, strict=True):
        name = (
            f"{df['city_id'].iloc[i].strip()}_{place[i]:07d}_{year[i]:04d}_{month[i]:02d}_"
            f"{north[i]:03d}_{lat[i]}_{lon[i]}_{df['panoid'].iloc[i].strip()}.jpg"
        )
        records.append(
            {
                "path": relative_posix(root / "Images" / city / name, root),
                "traversal": city,
                "role": "database" if is_first else "query",
                "lat": lat[i],
                "lon": lon[i],
                "heading": float(north[i]),
                "timestamp": f"{year[i]:04d}-{month[i]:02d}",
                "place_id": int(place[i]),
            }
        )
    return records


def read_gsv_cities(
    root: str | Path, cities: str | Iterable[str] | None = None, check_files: bool = True
) -> GeoImageTable:
    """Read GSV-Cities (all cities of ``Dataframes/``, or ``cities``) into one table.

    With ``check_files`` every image must exist (the error names the first missing one).
    """
    root = require_dataset_dir(root)
    frames = root / "Dataframes"
    found = sorted(frames.glob("*.csv")) if frames.is_dir() else []
    if not found:
        raise SemlocInputError(f"{frames}: no <city>.csv dataframes found")
    by_city = {p.stem: p for p in found}
    records = []
    for city in select_names(list(by_city), cities, "cities", root):
        records += _city_records(root, by_city[city])
    table = GeoImageTable.from_records(records, root=root, source=str(root))
    if check_files:
        table.check_files()
    return table
