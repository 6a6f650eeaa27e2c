"""Dataset readers: every on-disk format becomes a :class:`~semloc.data.table.GeoImageTable`.

``read_dataset(path)`` detects the format from the folder layout (or takes
``format=``) and calls the matching reader of :data:`READERS`; keyword arguments go
to that reader. Nothing downstream of a reader knows which format the data came in.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from semloc.data.readers.camvid import is_camvid_layout, read_camvid
from semloc.data.readers.csv_manifest import read_csv_manifest
from semloc.data.readers.malaga import read_malaga_downtown, read_malaga_streetview
from semloc.data.readers.robotcar_seasons import read_robotcar_seasons
from semloc.data.readers.synthtown import read_synthtown
from semloc.data.readers.utm_filenames import read_utm_filenames, utm_filename_fields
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
}

__all__ = ["READERS", "detect_format", "read_dataset", "utm_filename_fields"]


def _accepted() -> str:
    return ", ".join(READERS)


def detect_format(path: str | Path) -> str:
    """The :data:`READERS` key whose layout ``path`` has (first match, checked in this order).

    ``*.csv`` file -> csv; ``manifest.csv`` -> synthtown; ``ground_truth.csv`` +
    ``query/`` + ``ref/`` -> vprbench; ``Database/`` + ``Query/`` -> malaga-streetview;
    ``database/`` + ``queries/`` (also under ``images/<split>/``) -> utm-filenames;
    ``images/`` + ``3D-models/`` or ``robotcar_v2_train.txt`` or
    ``images/overcast-reference/`` -> robotcar-seasons; ``*_GPS.txt`` -> malaga-downtown;
    ``train/`` + ``trainannot/`` (or ``train_labels/``) -> camvid.
    """
    path = Path(path)
    if path.is_file():
        if path.suffix.lower() == ".csv":
            return "csv"
        raise SemlocInputError(
            f"{path}: a file but not a .csv manifest; accepted formats: {_accepted()}"
        )
    if not path.is_dir():
        raise SemlocInputError(f"{path}: dataset folder not found")
    entries = {p.name for p in path.iterdir()}
    images = path / "images"
    if "manifest.csv" in entries:
        return "synthtown"
    if {"ground_truth.csv", "query", "ref"} <= entries:
        return "vprbench"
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
    raise SemlocInputError(
        f"{path}: cannot detect the dataset format from the folder layout; "
        f"pass format= one of: {_accepted()}"
    )


def read_dataset(path: str | Path, format: str | None = None, **kwargs) -> GeoImageTable:
    """Read the dataset at ``path`` in ``format`` (detected when None) into a GeoImageTable.

    ``format`` is a :data:`READERS` key (``_`` and ``-`` are interchangeable); extra
    keyword arguments are passed to the reader. Raises :class:`SemlocInputError` for a
    missing path, an unknown or undetectable format, and any reader error.
    """
    path = Path(path)
    if not path.exists():
        raise SemlocInputError(f"{path}: dataset folder not found")
    if format is None:
        key = detect_format(path)
    else:
        key = format.strip().lower().replace("_", "-")
        if key not in READERS:
            raise SemlocInputError(
                f"{path}: unknown dataset format {format!r}; accepted formats: {_accepted()}"
            )
    return READERS[key](path, **kwargs)
