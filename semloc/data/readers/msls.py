"""Mapillary Street-level Sequences (MSLS; Warburg et al., CVPR 2020): the ``train_val`` part.

Layout, as the release archives extract::

    <root>/train_val/<city>/{database,query}/
        images/<key>.jpg
        raw.csv            key, lon, lat, ca, captured_at, pano  (after an unnamed index column)
        postprocessed.csv  key, utm (or easting, northing), night, control_panel,
                           view_direction, unique_cluster, ...
        seq_info.csv, subtask_index.csv  (not read)

``<root>`` may also be ``train_val/`` itself or one ``<city>`` folder. The rows are the
keys of ``postprocessed.csv`` in file order, each joined on ``key`` with its
``raw.csv`` row (a key missing there is an error). Per image: ``lat``/``lon`` from
raw.csv (WGS84 degrees; the UTM columns of postprocessed.csv, whose layout changed
between releases, are not read), ``heading`` = ``ca`` (compass angle, degrees; empty
is NaN), ``timestamp`` = ``captured_at`` as written (milliseconds since the UNIX
epoch), ``condition`` = ``night`` or ``day`` from postprocessed.csv's ``night`` flag;
traversal ``<city>-database`` (role database) or ``<city>-query`` (role query).
Panoramas (``pano`` true) are dropped unless ``keep_panoramas``, as MSLS's own loader
does. ``cities`` restricts the cities read. The ``test`` part has no positions and
is not read.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from semloc.data.readers.common import (
    csv_numbers,
    read_csv_strings,
    relative_posix,
    require_dataset_dir,
    select_names,
)
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError

ROLE_FOLDERS = ("database", "query")
POSTPROCESSED = "postprocessed.csv"
RAW = "raw.csv"
RAW_COLUMNS = ("key", "lon", "lat", "ca", "captured_at", "pano")
FLAGS = {"true": True, "1": True, "1.0": True, "false": False, "0": False, "0.0": False}


def _is_city(folder: Path) -> bool:
    return any((folder / role / POSTPROCESSED).is_file() for role in ROLE_FOLDERS)


def msls_cities(root: Path) -> dict[str, Path]:
    """{city: folder} of an MSLS root, ``train_val/`` folder or single city folder (maybe {})."""
    if _is_city(root):
        return {root.name: root}
    base = root / "train_val" if (root / "train_val").is_dir() else root
    if not base.is_dir():
        return {}
    return {d.name: d for d in sorted(base.iterdir()) if d.is_dir() and _is_city(d)}


def _flags(df: pd.DataFrame, column: str, path: Path) -> NDArray:
    text = df[column].str.strip().str.lower()
    known = text.isin(list(FLAGS)).to_numpy()
    if not known.all():
        i = int(np.flatnonzero(~known)[0])
        raise SemlocInputError(
            f"{path}:{i + 2}: field {column!r} is not a boolean (True/False): "
            f"{df[column].iloc[i]!r}"
        )
    return text.map(FLAGS).to_numpy(dtype=bool)


def _role_records(root: Path, city: str, folder: Path, keep_panoramas: bool) -> list[dict]:
    post_file, raw_file = folder / POSTPROCESSED, folder / RAW
    post = read_csv_strings(post_file, ("key", "night"))
    raw = read_csv_strings(raw_file, RAW_COLUMNS)
    night = _flags(post, "night", post_file)
    lat, lon = csv_numbers(raw, "lat", raw_file), csv_numbers(raw, "lon", raw_file)
    heading = csv_numbers(raw, "ca", raw_file, optional=True)
    pano = _flags(raw, "pano", raw_file)
    row_of = {key.strip(): i for i, key in enumerate(raw["key"])}
    records = []
    for frame, (key, is_night) in enumerate(zip(post["key"].str.strip(), night, strict=True)):
        i = row_of.get(key)
        if i is None:
            raise SemlocInputError(f"{raw_file}: no row for key {key!r} of {post_file.name}")
        if pano[i] and not keep_panoramas:
            continue
        records.append(
            {
                "path": relative_posix(folder / "images" / f"{key}.jpg", root),
                "traversal": f"{city}-{folder.name}",
                "role": folder.name,
                "lat": lat[i],
                "lon": lon[i],
                "frame": frame,
                "heading": heading[i],
                "timestamp": raw["captured_at"].iloc[i].strip(),
                "condition": "night" if is_night else "day",
            }
        )
    return records


def read_msls(
    root: str | Path,
    cities: str | Iterable[str] | None = None,
    keep_panoramas: bool = False,
    check_files: bool = True,
) -> GeoImageTable:
    """Read MSLS ``train_val`` cities (all, or ``cities``) into one table.

    With ``check_files`` every image must exist (the error names the first missing one).
    """
    root = require_dataset_dir(root)
    found = msls_cities(root)
    if not found:
        raise SemlocInputError(
            f"{root}: no MSLS city folder (<city>/database|query/{POSTPROCESSED}) in it "
            "or in train_val/"
        )
    records = []
    for city in select_names(list(found), cities, "cities", root):
        for role in ROLE_FOLDERS:
            records += _role_records(root, city, found[city] / role, keep_panoramas)
    table = GeoImageTable.from_records(records, root=root, source=str(root))
    if check_files:
        table.check_files()
    return table
