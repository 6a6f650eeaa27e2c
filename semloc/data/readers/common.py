"""Helpers shared by the dataset readers: folder checks, image listing, track interpolation.

Every reader lists images the same way (extensions ``.jpg``, ``.jpeg``, ``.png``, any
case, sorted by name) and reports problems the same way, so that "no images" or
"folder missing" read alike whatever the dataset format.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from semloc.errors import SemlocInputError

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png")


def require_dataset_dir(path: str | Path) -> Path:
    """``path`` as a :class:`Path`; raise ``"<path>: dataset folder not found"`` if not a folder."""
    path = Path(path)
    if not path.is_dir():
        raise SemlocInputError(f"{path}: dataset folder not found")
    return path


def list_images(folder: str | Path, recursive: bool = False) -> list[Path]:
    """Image files of ``folder`` (optionally of its subfolders too), sorted by relative path.

    Raises :class:`SemlocInputError` naming the folder when it is missing, and naming
    the folder and the searched extensions when it holds no image.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise SemlocInputError(f"{folder}: image folder not found")
    candidates = folder.rglob("*") if recursive else folder.iterdir()
    images = sorted(
        (p for p in candidates if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()),
        key=lambda p: p.relative_to(folder).as_posix(),
    )
    if not images:
        where = "under" if recursive else "in"
        exts = ", ".join(f"*{e}" for e in IMAGE_EXTENSIONS)
        raise SemlocInputError(f"{folder}: no images found {where} it (searched {exts}, any case)")
    return images


def relative_posix(path: Path, root: Path) -> str:
    """The table's ``path`` of a file: relative to ``root`` with forward slashes when under it,
    else absolute."""
    return path.relative_to(root).as_posix() if path.is_relative_to(root) else path.as_posix()


def interpolate_track(
    track_t: NDArray, track_lat: NDArray, track_lon: NDArray, t: NDArray
) -> tuple[NDArray, NDArray, NDArray]:
    """Positions at times ``t`` by linear interpolation in time along a GPS/INS track.

    Returns ``(lat, lon, inside)`` where ``inside`` marks the times within the track's
    time span; outside it positions would be extrapolated, so they are NaN instead.
    The track is sorted by time first. Linear interpolation in degrees is exact to
    millimetres between fixes a few metres apart.
    """
    order = np.argsort(track_t, kind="stable")
    tt, la, lo = track_t[order], track_lat[order], track_lon[order]
    t = np.asarray(t, dtype=np.float64)
    inside = (t >= tt[0]) & (t <= tt[-1])
    lat = np.where(inside, np.interp(t, tt, la), np.nan)
    lon = np.where(inside, np.interp(t, tt, lo), np.nan)
    return lat, lon, inside
