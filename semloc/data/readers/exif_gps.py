"""A folder of photos geo-tagged in their EXIF header (a phone's or a GPS camera's JPEGs).

Layout::

    <root>/*.jpg|jpeg|png    each with an EXIF GPSInfo IFD (tag 0x8825)

Read per image, from the header only (Pillow opens files lazily; no pixel is decoded):
``GPSLatitude`` / ``GPSLongitude`` (three rationals: degrees, minutes, seconds) with
``GPSLatitudeRef`` ``N``/``S`` and ``GPSLongitudeRef`` ``E``/``W`` (south and west are
negative) -> lat/lon; ``GPSImgDirection`` (degrees, true or magnetic north as the
camera wrote it, uncorrected) -> ``heading`` when present; ``DateTimeOriginal`` of the
Exif IFD (``YYYY:MM:DD HH:MM:SS`` as written) -> ``timestamp`` when present.

The table is one traversal named after the folder, every row of role ``role``
(``database`` by default: a map; ``query`` for photos to localize), frames in name
order. An image without GPS tags is an error naming the first such file, unless
``skip_without_gps`` (they are then left out, with a logged warning); malformed GPS
tags (a negative part, minutes or seconds of 60 or more, degrees above 90 / 180, a sum
outside the globe) are always an error naming the file. :func:`exif_position` reads one
file's position.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

from PIL import ExifTags, Image

from semloc.data.readers.common import list_images, relative_posix, require_dataset_dir
from semloc.data.table import ROLES, GeoImageTable
from semloc.errors import SemlocInputError
from semloc.geo import check_position

log = logging.getLogger(__name__)

GPS = ExifTags.GPS


def _exif(path: Path) -> Image.Exif:
    try:
        with Image.open(path) as image:
            return image.getexif()
    except (OSError, SyntaxError, ValueError) as exc:
        raise SemlocInputError(f"{path}: not a readable image ({exc})") from None


def _degrees(gps: dict, value_tag: int, ref_tag: int, refs: str, path: Path) -> float:
    """Signed decimal degrees of a DMS tag; ``refs`` is "NS" or "EW" (the second negative).

    Each part is checked, not just the sum: 48°75' or 48°51'75" is no position a receiver
    writes (a corrupt or hand-edited tag), and the sum alone would hide it as 49.25°."""
    name = GPS(value_tag).name
    ref = str(gps.get(ref_tag, "")).strip("\x00 ").upper()
    most = 90 if refs == "NS" else 180
    try:
        d, m, s = (float(v) for v in gps[value_tag])
    except (TypeError, ValueError, ZeroDivisionError):
        d = m = s = math.nan
    finite = all(math.isfinite(v) and v >= 0 for v in (d, m, s))
    if not (finite and d <= most and m < 60 and s < 60) or ref not in list(refs):
        raise SemlocInputError(
            f"{path}: EXIF {name} {gps[value_tag]!r} / {GPS(ref_tag).name} {ref!r}: expected "
            f"three non-negative rationals (degrees <= {most}, minutes < 60, seconds < 60) "
            f"and {' or '.join(refs)}"
        )
    value = d + m / 60 + s / 3600
    return -value if ref == refs[1] else value


def _position(gps: dict, path: Path) -> tuple[float, float] | None:
    has = (GPS.GPSLatitude in gps, GPS.GPSLongitude in gps)
    if not any(has):
        return None
    if not all(has):
        raise SemlocInputError(f"{path}: EXIF GPS has only one of GPSLatitude, GPSLongitude")
    lat = _degrees(gps, GPS.GPSLatitude, GPS.GPSLatitudeRef, "NS", path)
    lon = _degrees(gps, GPS.GPSLongitude, GPS.GPSLongitudeRef, "EW", path)
    return check_position(lat, lon, f"{path}: EXIF GPS")  # 90°0'30" passes each part's check


def exif_position(path: str | Path) -> tuple[float, float] | None:
    """WGS84 ``(lat, lon)`` in degrees from a photo's EXIF GPS tags, None when it has none.

    Raises :class:`SemlocInputError` naming the file when it is not a readable image or
    its GPS tags are malformed.
    """
    path = Path(path)
    return _position(dict(_exif(path).get_ifd(ExifTags.IFD.GPSInfo)), path)


def _heading(gps: dict, path: Path) -> float:
    """``GPSImgDirection`` in degrees, NaN when absent."""
    value = gps.get(GPS.GPSImgDirection)
    try:
        return math.nan if value is None else float(value)
    except (TypeError, ValueError):
        raise SemlocInputError(
            f"{path}: EXIF GPSImgDirection {value!r}: expected a rational (degrees)"
        ) from None


def read_exif_gps(
    root: str | Path, role: str = "database", skip_without_gps: bool = False
) -> GeoImageTable:
    """Read a folder of EXIF geo-tagged photos into one traversal of role ``role``."""
    root = require_dataset_dir(root)
    if role not in ROLES:
        raise SemlocInputError(f"role must be one of {'|'.join(ROLES)}, got {role!r}")
    records: list[dict] = []
    skipped = 0
    for path in list_images(root):
        exif = _exif(path)
        gps = dict(exif.get_ifd(ExifTags.IFD.GPSInfo))
        position = _position(gps, path)
        if position is None:
            if not skip_without_gps:
                raise SemlocInputError(
                    f"{path}: no EXIF GPS position (GPSLatitude/GPSLongitude); "
                    "pass skip_without_gps=True to leave such images out"
                )
            skipped += 1
            continue
        taken = exif.get_ifd(ExifTags.IFD.Exif).get(ExifTags.Base.DateTimeOriginal, "")
        records.append(
            {
                "path": relative_posix(path, root),
                "traversal": root.name,
                "role": role,
                "lat": position[0],
                "lon": position[1],
                "frame": len(records),
                "heading": _heading(gps, path),
                "timestamp": str(taken).strip("\x00 "),
            }
        )
    if skipped:
        log.warning("%s: %d images without EXIF GPS left out", root, skipped)
    if not records:
        raise SemlocInputError(f"{root}: no image with an EXIF GPS position")
    return GeoImageTable.from_records(records, root=root, source=str(root))
