"""Malaga readers: the Malaga Streetview Challenge and Malaga Downtown (Malaga Urban dataset).

**Malaga Streetview Challenge** (thesis Section 3.1.1): the 1571-image Malaga Downtown
Base map plus 436 Google Streetview queries::

    <root>/Database/*.jpg   + Database/Database_inRad_Lat_Lon.mat   (database)
    <root>/Query/*.jpg      + Query/Query_inRad_Lat_Lon.mat         (query)

(any single ``*.mat`` in the folder is accepted when the expected name is absent).
The variable names inside the .mat are not documented, so the file must hold either
exactly one numeric ``n x 2`` array (column 0 latitude, column 1 longitude) or two
n-vectors whose names contain ``lat`` and ``lon``/``lng``. Angles are RADIANS (as the
file name says). Row ``i`` belongs to the ``i``-th image of the folder sorted by name;
the counts must agree. MATLAB v5/v7 files are read with :func:`scipy.io.loadmat`,
v7.3 (HDF5) files with ``h5py`` when it is installed.

**Malaga Downtown** (Blanco-Claraco et al., IJRR 2014; files as in the dataset's
``README_extracts.txt``)::

    <root>/*_all-sensors_GPS.txt                  GPS log (any single *_GPS.txt)
    <root>/<images folder>/img_CAMERA1_<unix time>_{left,right}.jpg

The GPS log has a ``%`` header line and whitespace-separated columns ``Time`` (UNIX
seconds), ``Lat``, ``Lon`` (WGS84, RADIANS per the dataset README), ``Alt``, ``fix``
(0 = signal lost), ``#sats``, ``speed``, ``dir``, ``Local X/Y/Z``, ``rawlog ID``, ...;
only columns 0, 1, 2 and 4 are used and rows with ``fix == 0`` are dropped. The images
folder is the one holding ``*_left`` images, preferring ``*rectified*1024x768*``, then
other ``*rectified*`` folders, then ``Images/`` (or pass ``image_dir``). Only left
images are kept (both cameras look forward), each placed by linear interpolation of
the GPS track at its time stamp (images outside the GPS time span are dropped), then
every ``every``-th image is kept: ``every=20`` at 20 fps gives the thesis's ~5 m
spaced *Malaga Downtown Base* (Section 3.1).
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from semloc.data.readers.common import (
    interpolate_track,
    list_images,
    relative_posix,
    require_dataset_dir,
)
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError

log = logging.getLogger(__name__)

DOWNTOWN_TRAVERSAL = "malaga-downtown"
STREETVIEW_TRAVERSAL = "malaga-streetview"
STREETVIEW_FOLDERS = {
    "Database": (DOWNTOWN_TRAVERSAL, "database"),
    "Query": (STREETVIEW_TRAVERSAL, "query"),
}
STEREO_NAME = re.compile(r"^img_CAMERA\d+_(?P<time>\d+(?:\.\d+)?)_(?P<side>left|right)$")


def to_degrees(
    lat: NDArray, lon: NDArray, angle_unit: str, source: Path
) -> tuple[NDArray, NDArray]:
    """Latitude/longitude in degrees from ``angle_unit`` ``"rad"`` or ``"deg"``.

    Radians beyond +-pi/2 (lat) or +-pi (lon) mean the file holds degrees: that is
    reported instead of producing coordinates thousands of degrees off.
    """
    if angle_unit == "deg":
        return lat, lon
    if angle_unit != "rad":
        raise SemlocInputError(f"angle_unit must be 'rad' or 'deg', got {angle_unit!r}")
    bad = (np.abs(lat) > np.pi / 2) | (np.abs(lon) > np.pi)
    if bad.any():
        raise SemlocInputError(
            f"{source}: values exceed the radian range (|lat| <= pi/2, |lon| <= pi) in rows "
            f"{np.flatnonzero(bad)[:5].tolist()}: the file looks like degrees "
            "(pass angle_unit='deg')"
        )
    return np.degrees(lat), np.degrees(lon)


# ------------------------------------------------------------------ .mat files
def _load_mat_hdf5(path: Path) -> dict[str, np.ndarray]:
    try:
        import h5py
    except ImportError:
        raise SemlocInputError(
            f"{path}: MATLAB v7.3 (HDF5) .mat file; install h5py to read it, "
            "or re-save it in MATLAB with save(..., '-v7')"
        ) from None
    with h5py.File(path, "r") as f:
        # MATLAB writes column-major arrays: h5py shows their dimensions reversed.
        return {k: np.asarray(v).T for k, v in f.items() if isinstance(v, h5py.Dataset)}


def load_mat(path: Path) -> dict[str, np.ndarray]:
    """The user variables of a .mat file (v5/v7 via scipy, v7.3 via h5py)."""
    import scipy.io
    from scipy.io.matlab import MatReadError

    if not path.is_file():
        raise SemlocInputError(f"{path}: coordinates file not found")
    try:
        data = scipy.io.loadmat(path)
    except NotImplementedError:  # scipy's answer to a v7.3 (HDF5) file
        return _load_mat_hdf5(path)
    except (MatReadError, ValueError, OSError, TypeError, IndexError) as exc:  # IndexError: < 128 B
        raise SemlocInputError(f"{path}: not a readable MATLAB .mat file ({exc})") from None
    return {k: v for k, v in data.items() if not k.startswith("__")}


def mat_latlon(path: Path) -> tuple[NDArray, NDArray]:
    """(lat, lon) vectors of a coordinates .mat (one ``n x 2`` array, or lat and lon vectors)."""
    arrays = {
        k: np.asarray(v)
        for k, v in load_mat(path).items()
        if isinstance(v, np.ndarray) and np.issubdtype(v.dtype, np.number) and v.size > 0
    }
    pairs = [k for k, v in arrays.items() if v.ndim == 2 and v.shape[1] == 2]
    vectors = {k: v.ravel() for k, v in arrays.items() if v.ndim <= 2 and min(v.shape) == 1}
    if len(pairs) == 1:
        xy = arrays[pairs[0]].astype(np.float64)
        return xy[:, 0], xy[:, 1]
    lat = [k for k in vectors if "lat" in k.lower()]
    lon = [k for k in vectors if "lon" in k.lower() or "lng" in k.lower()]
    if not pairs and len(lat) == 1 and len(lon) == 1 and lat != lon:
        la, lo = vectors[lat[0]], vectors[lon[0]]
        if len(la) == len(lo):
            return la.astype(np.float64), lo.astype(np.float64)
    shapes = ", ".join(f"{k} {v.shape}" for k, v in arrays.items()) or "none"
    raise SemlocInputError(
        f"{path}: expected exactly one numeric n x 2 array (lat, lon) or two equal-length "
        f"vectors named *lat* and *lon*; numeric variables found: {shapes}"
    )


def _coordinates_file(folder: Path) -> Path:
    expected = folder / f"{folder.name}_inRad_Lat_Lon.mat"
    if expected.is_file():
        return expected
    mats = (
        sorted(p for p in folder.iterdir() if p.suffix.lower() == ".mat") if folder.is_dir() else []
    )
    if len(mats) != 1:
        found = ", ".join(p.name for p in mats) or "none"
        raise SemlocInputError(
            f"{folder}: expected the coordinates file {expected.name} (or a single .mat); "
            f"found {found}"
        )
    return mats[0]


def read_malaga_streetview(root: str | Path, angle_unit: str = "rad") -> GeoImageTable:
    """Read the Malaga Streetview Challenge: ``Database/`` (map) and ``Query/`` (Streetview)."""
    root = require_dataset_dir(root)
    records = []
    for folder_name, (traversal, role) in STREETVIEW_FOLDERS.items():
        folder = root / folder_name
        images = list_images(folder)
        mat = _coordinates_file(folder)
        lat, lon = mat_latlon(mat)
        if len(lat) != len(images):
            raise SemlocInputError(
                f"{mat}: {len(lat)} coordinate rows but {len(images)} images in {folder}"
            )
        lat, lon = to_degrees(lat, lon, angle_unit, mat)
        records += [
            {
                "path": relative_posix(p, root),
                "traversal": traversal,
                "role": role,
                "lat": la,
                "lon": lo,
                "frame": i,
            }
            for i, (p, la, lo) in enumerate(zip(images, lat, lon, strict=True))
        ]
    return GeoImageTable.from_records(records, root=root, source=str(root))


# ------------------------------------------------------------- Malaga Downtown
def read_malaga_gps(path: str | Path, angle_unit: str = "rad") -> tuple[NDArray, NDArray, NDArray]:
    """(time, lat, lon) in seconds and degrees of a Malaga ``*_GPS.txt``, fix-lost rows removed."""
    path = Path(path)
    if not path.is_file():
        raise SemlocInputError(f"{path}: GPS file not found")
    try:
        data = np.loadtxt(path, comments="%", ndmin=2)
    except ValueError as exc:
        raise SemlocInputError(f"{path}: not a numeric GPS table ({exc})") from None
    if data.shape[0] == 0 or data.shape[1] < 3:
        raise SemlocInputError(f"{path}: expected rows 'Time Lat Lon ...', got shape {data.shape}")
    if data.shape[1] > 4:
        data = data[data[:, 4] != 0]  # fix == 0: signal lost
    if len(data) < 2:
        raise SemlocInputError(f"{path}: fewer than 2 GPS fixes with signal (fix != 0)")
    lat, lon = to_degrees(data[:, 1], data[:, 2], angle_unit, path)
    return data[:, 0], lat, lon


def _gps_file(root: Path) -> Path:
    found = sorted(root.glob("*_all-sensors_GPS.txt")) or sorted(root.glob("*_GPS.txt"))
    if len(found) != 1:
        names = ", ".join(p.name for p in found) or "none"
        raise SemlocInputError(
            f"{root}: expected one *_all-sensors_GPS.txt (or *_GPS.txt); found {names}"
        )
    return found[0]


def _left_images(folder: Path) -> list[tuple[Path, str]]:
    out = []
    for p in list_images(folder):
        m = STEREO_NAME.match(p.stem)
        if m and m["side"] == "left":
            out.append((p, m["time"]))
    return out


def _image_dir_rank(folder: Path) -> tuple[bool, bool, str]:
    """Sort key: rectified 1024x768 images first, then other rectified ones, then the rest."""
    return ("rectified" not in folder.name, "1024x768" not in folder.name, folder.name)


def _image_dir(root: Path) -> Path:
    folders = [root] + sorted(p for p in root.iterdir() if p.is_dir())
    with_left = [f for f in folders if any(STEREO_NAME.match(p.stem) for p in f.glob("*_left.*"))]
    if not with_left:
        raise SemlocInputError(
            f"{root}: no folder with stereo images named img_CAMERA1_<time>_left.jpg "
            "(searched the folder and its subfolders)"
        )
    return min(with_left, key=_image_dir_rank)


def read_malaga_downtown(
    root: str | Path,
    every: int = 20,
    gps_file: str | Path | None = None,
    image_dir: str | Path | None = None,
    angle_unit: str = "rad",
) -> GeoImageTable:
    """Read Malaga Downtown: left stereo images placed on the GPS track, every ``every``-th kept.

    The result is one database traversal ``malaga-downtown`` (the prior map) with the
    image time stamp (UNIX seconds, as in the file name) in ``timestamp``.
    """
    root = require_dataset_dir(root)
    if not isinstance(every, int) or every < 1:
        raise SemlocInputError(f"every must be a positive integer, got {every!r}")
    gps = Path(gps_file) if gps_file is not None else _gps_file(root)
    folder = Path(image_dir) if image_dir is not None else _image_dir(root)
    t_gps, lat_gps, lon_gps = read_malaga_gps(gps, angle_unit)
    left = _left_images(folder)
    if not left:
        raise SemlocInputError(f"{folder}: no left stereo images named img_CAMERA1_<time>_left.jpg")
    left.sort(key=lambda item: float(item[1]))
    times = np.array([float(t) for _, t in left])
    lat, lon, inside = interpolate_track(t_gps, lat_gps, lon_gps, times)
    if not inside.any():
        raise SemlocInputError(
            f"{folder}: no image time stamp within the GPS time span of {gps} "
            f"({t_gps.min():.3f}..{t_gps.max():.3f} s)"
        )
    if not inside.all():
        log.warning("%s: %d images outside the GPS time span dropped", folder, (~inside).sum())
    keep = np.flatnonzero(inside)[::every]
    records = [
        {
            "path": relative_posix(left[k][0], root),
            "traversal": DOWNTOWN_TRAVERSAL,
            "role": "database",
            "lat": lat[k],
            "lon": lon[k],
            "frame": i,
            "timestamp": left[k][1],
        }
        for i, k in enumerate(keep)
    ]
    return GeoImageTable.from_records(records, root=root, source=str(root))
