"""Datasets in the ``@``-separated file-name convention of the public VPR benchmark tooling.

The convention (gmberton's ``datasets_vg`` / VPR-datasets-downloader, used by the
deep-visual-geo-localization-benchmark; Pitts30k, St Lucia, SF-XL, Tokyo 24/7, ...)
stores each image's position in its file name::

    @ UTM_east @ UTM_north @ UTM_zone_number @ UTM_zone_letter @ lat @ lon @ pano_id
      @ tile_num @ heading @ pitch @ roll @ height @ timestamp @ note @ .jpg

e.g. ``@0543256.96@4178906.70@10@S@037.75643@-122.50859@...@.jpg``. Split on ``@``,
field 1 is the easting, 2 the northing, 3 the zone number, 4 the zone *latitude band*
letter (C..X; ``N`` and above are the northern hemisphere, so ``S`` is north!), 5/6
lat/lon in degrees, then pano id, tile, heading and pitch (degrees), roll, height,
timestamp (``YYYYMMDD_hhmmss``, any prefix) and a free note. Any field may be empty
except the UTM coordinates. Positions come from lat/lon when the name has them, else
from the UTM fields (:func:`semloc.geo.utm_to_wgs84`).

Layouts: ``<root>/database`` + ``<root>/queries``, or the downloader's
``<root>/images/<split>/database`` + ``.../queries`` (``split`` = train | val | test,
which then fills the table's ``split`` column); images are searched recursively. Or a
photo folder: ``<root>/@...@.jpg`` directly (no such subfolders, the first image by name
``@``-named), one traversal named after the folder, every image a ``database`` row.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from semloc.data.readers.common import (
    IMAGE_EXTENSIONS,
    list_images,
    relative_posix,
    require_dataset_dir,
)
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.geo import check_position, utm_to_wgs84

FIELDS = (
    "utm_east",
    "utm_north",
    "utm_zone",
    "utm_letter",
    "lat",
    "lon",
    "pano_id",
    "tile_num",
    "heading",
    "pitch",
    "roll",
    "height",
    "timestamp",
    "note",
)
NUMERIC = ("utm_east", "utm_north", "lat", "lon", "heading", "pitch", "roll", "height")
ROLE_FOLDERS = {"database": "database", "queries": "query"}
ZONE_LETTERS = "CDEFGHJKLMNPQRSTUVWX"


def _number(text: str, name: str, field: str) -> float:
    try:
        return float(text) if text.strip() else float("nan")
    except ValueError:
        raise SemlocInputError(f"{name}: field {field!r} is not a number: {text!r}") from None


def utm_filename_fields(name: str) -> dict:
    """Parse one ``@``-convention file name into its fields (see the module docstring).

    Returns a dict with the keys of :data:`FIELDS` (missing trailing fields are
    empty): numeric fields as floats (NaN when empty), ``utm_zone`` as int or None,
    the rest as strings. ``name`` may be a path; only its last component is parsed.
    Raises :class:`SemlocInputError` naming the file when it does not follow the
    convention or a numeric field is not a number.
    """
    base = Path(name).name
    stem = (
        base[: -len(Path(base).suffix)] if Path(base).suffix.lower() in IMAGE_EXTENSIONS else base
    )
    parts = stem.split("@")
    if len(parts) < 4 or parts[0] != "":
        raise SemlocInputError(
            f"{base}: not an '@'-convention file name "
            "(expected '@east@north@zone@letter@lat@lon@...')"
        )
    values = dict(zip(FIELDS, parts[1 : 1 + len(FIELDS)], strict=False))
    out: dict = {f: values.get(f, "") for f in FIELDS}
    for f in NUMERIC:
        out[f] = _number(out[f], base, f)
    zone = out["utm_zone"].strip()
    out["utm_zone"] = int(zone) if zone.isdigit() else None
    out["utm_letter"] = out["utm_letter"].strip().upper()
    if np.isnan(out["utm_east"]) or np.isnan(out["utm_north"]):
        raise SemlocInputError(f"{base}: UTM easting/northing (fields 1 and 2) are required")
    return out


def fields_latlon(fields: dict, name: str) -> tuple[float, float]:
    """WGS84 lat/lon of parsed fields: from the name's lat/lon, else from its UTM fields;
    either checked (:func:`~semloc.geo.check_position`), naming the file."""
    if not (np.isnan(fields["lat"]) or np.isnan(fields["lon"])):
        return check_position(fields["lat"], fields["lon"], f"{name}: lat/lon")
    zone, letter = fields["utm_zone"], fields["utm_letter"]
    if zone is None or not 1 <= zone <= 60 or len(letter) != 1 or letter not in ZONE_LETTERS:
        raise SemlocInputError(
            f"{Path(name).name}: no lat/lon and no valid UTM zone (number 1..60 and "
            f"latitude band letter C..X) in the name, cannot place it"
        )
    lat, lon = utm_to_wgs84(fields["utm_east"], fields["utm_north"], zone, northern=letter >= "N")
    return check_position(float(lat), float(lon), f"{name}: UTM east/north")


def has_utm_names(folder: Path) -> bool:
    """True when the first image directly in ``folder`` (by name) has an ``@``-convention name."""
    images = sorted(p.name for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS)
    try:
        return bool(images) and bool(utm_filename_fields(images[0]))
    except SemlocInputError:
        return False


def _role_folders(root: Path, split: str) -> tuple[Path, str, dict[str, str]]:
    """``(base folder, split value, {image subfolder: role})`` of the dataset at ``root``."""
    flat = root / "database"
    if flat.is_dir() and (root / "queries").is_dir():
        return root, "", ROLE_FOLDERS
    nested = root / "images" / split
    if (nested / "database").is_dir() and (nested / "queries").is_dir():
        return nested, split, ROLE_FOLDERS
    if has_utm_names(root):
        return root, "", {"": "database"}
    raise SemlocInputError(
        f"{root}: expected 'database/' and 'queries/' folders in it or in images/{split}/, "
        "or '@'-named images directly in it"
    )


def read_utm_filenames(root: str | Path, split: str = "test") -> GeoImageTable:
    """Read a ``database/`` + ``queries/`` dataset whose image names carry their position.

    ``split`` picks ``images/<split>/`` in the downloader layout (ignored for the flat
    layout). Traversals are named ``database`` and ``queries`` (a photo folder: after the
    folder); ``frame`` is the index in the sorted file list; ``heading`` and ``timestamp``
    are taken from the name.
    """
    root = require_dataset_dir(root)
    base, split_value, folders = _role_folders(root, split)
    records = []
    for folder, role in folders.items():
        for frame, path in enumerate(list_images(base / folder, recursive=bool(folder))):
            fields = utm_filename_fields(path.name)
            lat, lon = fields_latlon(fields, str(path))
            records.append(
                {
                    "path": relative_posix(path, root),
                    "traversal": folder or root.name,
                    "role": role,
                    "lat": lat,
                    "lon": lon,
                    "frame": frame,
                    "split": split_value,
                    "heading": fields["heading"],
                    "timestamp": fields["timestamp"],
                }
            )
    return GeoImageTable.from_records(records, root=root, source=str(root))
