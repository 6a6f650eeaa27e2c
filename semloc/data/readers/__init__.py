"""Dataset readers: every on-disk format becomes a :class:`~semloc.data.table.GeoImageTable`.

``read_dataset(path)`` detects the format from the folder layout (or takes
``format=``) and calls the matching reader of :data:`READERS`; keyword arguments go
to that reader. Nothing downstream of a reader knows which format the data came in.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from semloc.data.readers.camvid import is_camvid_layout, read_camvid
from semloc.data.readers.common import IMAGE_EXTENSIONS
from semloc.data.readers.csv_manifest import read_csv_manifest
from semloc.data.readers.exif_gps import exif_position, read_exif_gps
from semloc.data.readers.gsv_cities import read_gsv_cities
from semloc.data.readers.malaga import read_malaga_downtown, read_malaga_streetview
from semloc.data.readers.msls import msls_cities, read_msls
from semloc.data.readers.paired_folders import read_paired_folders
from semloc.data.readers.pittsburgh import MAT_NAME, netvlad_mats, read_pittsburgh
from semloc.data.readers.robotcar_seasons import read_robotcar_seasons
from semloc.data.readers.synthtown import read_synthtown
from semloc.data.readers.utm_filenames import (
    has_utm_names,
    read_utm_filenames,
    utm_filename_fields,
)
from semloc.data.readers.vprbench import read_vprbench
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError

READERS: dict[str, Callable[..., GeoImageTable]] = {
    "synthtown": read_synthtown,
    "csv": read_csv_manifest,
    "utm-filenames": read_utm_filenames,
    "vprbench": read_vprbench,
    "malaga-streetview": read_malaga_streetview,
    "malaga-downtown": read_malaga_downtown,
    "robotcar-seasons": read_robotcar_seasons,
    "camvid": read_camvid,
    "pittsburgh": read_pittsburgh,
    "msls": read_msls,
    "gsv-cities": read_gsv_cities,
    "paired-folders": read_paired_folders,
    "exif-gps": read_exif_gps,
}

__all__ = ["READERS", "detect_format", "read_dataset", "resolve_format", "utm_filename_fields"]


def _accepted() -> str:
    return ", ".join(READERS)


def _has_exif_gps(folder: Path) -> bool:
    """True when the first image of ``folder`` (by name) carries an EXIF GPS position."""
    images = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS)
    try:
        return bool(images) and exif_position(images[0]) is not None
    except SemlocInputError:
        return False


def detect_format(path: str | Path) -> str:
    """The :data:`READERS` key whose layout ``path`` has (first match, checked in this order).

    Files: ``*.csv`` -> csv; ``pitts*.mat`` / ``tokyo*.mat`` -> pittsburgh. Folders:
    ``manifest.csv`` -> synthtown; ``ground_truth.csv`` + ``query/`` + ``ref/`` ->
    vprbench; ``query/`` + ``ref/`` without it -> paired-folders; ``Database/`` +
    ``Query/`` -> malaga-streetview; ``database/`` + ``queries/`` (also under
    ``images/<split>/``) -> utm-filenames; ``images/`` + ``3D-models/`` or
    ``robotcar_v2_train.txt`` or ``images/overcast-reference/`` -> robotcar-seasons;
    ``*_GPS.txt`` -> malaga-downtown; ``train/`` + ``trainannot/`` (or
    ``train_labels/``) -> camvid; ``train_val/<city>/`` or ``<city>/`` or one city's
    ``database|query/postprocessed.csv`` -> msls; ``Dataframes/`` + ``Images/`` ->
    gsv-cities; ``pitts*.mat`` / ``tokyo*.mat`` in it or in ``datasets/`` -> pittsburgh;
    images whose first (by name) has an ``@``-convention name -> utm-filenames (a photo
    folder), or else EXIF GPS tags -> exif-gps.
    """
    path = Path(path)
    if path.is_file():
        if path.suffix.lower() == ".csv":
            return "csv"
        if MAT_NAME.match(path.name):
            return "pittsburgh"
        raise SemlocInputError(
            f"{path}: a file but neither a .csv manifest nor a NetVLAD pitts*.mat / tokyo*.mat; "
            f"accepted formats: {_accepted()}"
        )
    if not path.is_dir():
        raise SemlocInputError(f"{path}: dataset folder not found")
    entries = {p.name for p in path.iterdir()}
    images = path / "images"
    if "manifest.csv" in entries:
        return "synthtown"
    if {"ground_truth.csv", "query", "ref"} <= entries:
        return "vprbench"
    if {"query", "ref"} <= entries:
        return "paired-folders"
    if {"Database", "Query"} <= entries:
        return "malaga-streetview"
    nested = images.is_dir() and any(
        (d / "database").is_dir() and (d / "queries").is_dir() for d in images.iterdir()
    )
    if {"database", "queries"} <= entries or nested:
        return "utm-filenames"
    if "images" in entries and (
        {"3D-models", "robotcar_v2_train.txt"} & entries or (images / "overcast-reference").is_dir()
    ):
        return "robotcar-seasons"
    if any(name.endswith("_GPS.txt") for name in entries):
        return "malaga-downtown"
    if is_camvid_layout(path):
        return "camvid"
    if msls_cities(path):
        return "msls"
    if {"Dataframes", "Images"} <= entries:
        return "gsv-cities"
    if netvlad_mats(path):
        return "pittsburgh"
    if has_utm_names(path):
        return "utm-filenames"
    if _has_exif_gps(path):
        return "exif-gps"
    raise SemlocInputError(
        f"{path}: cannot detect the dataset format from the folder layout; "
        f"pass format= one of: {_accepted()}"
    )


def resolve_format(path: str | Path, format: str | None = None) -> str:
    """The :data:`READERS` key for ``path``: ``format`` normalised (``_`` and ``-`` are
    interchangeable), or the detected one when None. Raises :class:`SemlocInputError` for
    a missing path and an unknown or undetectable format."""
    path = Path(path)
    if not path.exists():
        raise SemlocInputError(f"{path}: dataset folder not found")
    if format is None:
        return detect_format(path)
    key = format.strip().lower().replace("_", "-")
    if key not in READERS:
        raise SemlocInputError(
            f"{path}: unknown dataset format {format!r}; accepted formats: {_accepted()}"
        )
    return key


def read_dataset(path: str | Path, format: str | None = None, **kwargs) -> GeoImageTable:
    """Read the dataset at ``path`` in ``format`` (detected when None) into a GeoImageTable.

    ``format`` is a :data:`READERS` key (see :func:`resolve_format`); extra keyword
    arguments are passed to the reader. Raises :class:`SemlocInputError` for a missing
    path, an unknown or undetectable format, and any reader error.
    """
    return READERS[resolve_format(path, format)](Path(path), **kwargs)
