"""RobotCar Seasons (Sattler et al., CVPR 2018; visuallocalization.net release).

Files read (paths relative to the dataset root):

- ``images/<condition>/rear/<timestamp>.jpg`` -- rear-camera images, one folder per
  condition (``overcast-reference``, ``dawn``, ``dusk``, ``night``, ``night-rain``,
  ``overcast-summer``, ``overcast-winter``, ``rain``, ``snow``, ``sun``); the doubly
  nested ``images/<condition>/<condition>/rear`` left by unzipping is accepted too.
  ``<timestamp>`` is the UNIX time in microseconds (as in the Oxford RobotCar data).
  ``left``/``right`` cameras are ignored (``camera`` selects another).
- Camera poses, by default every one of these that exists:

  * ``3D-models/all-merged/all.nvm`` -- the reference SfM model (VisualSFM NVM_V3):
    after the ``NVM_V3`` line and the camera count, one line per camera
    ``<name> <focal> <qw qx qy qz> <cx cy cz> <radial> 0`` where ``c`` is the camera
    CENTRE in model coordinates (names like ``./overcast-reference/rear/<ts>.png``;
    the release ships .jpg images, so images are matched by time stamp, not name).
  * ``robotcar_v2_train.txt`` -- the public v2 training query poses: per line
    ``<condition>/<camera>/<ts>.jpg`` and a row-major 4x4 camera-to-world matrix
    ``[R c; 0 1]``, so the centre is its last column (kapture and the RobotCar Seasons
    tools invert it to get world-to-camera).

  Extra ``pose_files`` may also use the benchmark's submission / COLMAP convention
  ``<name> qw qx qy qz tx ty tz`` (world-to-camera), whose centre is ``C = -R^T t``.
  Images without a pose are dropped: the official test queries' poses are withheld,
  so in poses mode only the ~200 public training queries per condition remain.
- Alternatively ``ins_files={condition: csv}``: Oxford RobotCar SDK ``gps/ins.csv`` or
  ``gps/gps.csv`` of the traversal behind each condition (not part of the Seasons
  release; columns ``timestamp`` in microseconds, ``latitude``, ``longitude`` in degrees),
  linearly interpolated at every image time stamp (images outside the log are dropped).

Assumptions in poses mode: the model frame is metric (the benchmark's 0.25/0.5/5 m
thresholds are measured in it) but its axes are not geo-referenced, so the camera
centres are projected onto their best-fit horizontal plane (the two principal axes of
all centres, or ``plane_axes`` when the up axis is known) and placed around ``origin``
(default: central Oxford) with :func:`semloc.geo.enu_to_wgs84`. Distances between
images -- all that recall@D needs -- are then kept (to the < 0.5 % by which the
metrics' spherical haversine differs from the ellipsoid); the absolute lat/lon and the
orientation of the map are not meaningful.

The ``reference`` traversal is the database, all others are queries.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator, Mapping, Sequence
from itertools import chain, islice
from pathlib import Path, PurePosixPath

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from semloc.data.readers.common import (
    interpolate_track,
    list_images,
    relative_posix,
    require_dataset_dir,
)
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.geo import enu_to_wgs84

log = logging.getLogger(__name__)

REFERENCE = "overcast-reference"
CONDITIONS = (
    REFERENCE,
    "dawn",
    "dusk",
    "night",
    "night-rain",
    "overcast-summer",
    "overcast-winter",
    "rain",
    "snow",
    "sun",
)
DEFAULT_POSE_FILES = ("3D-models/all-merged/all.nvm", "robotcar_v2_train.txt")
OXFORD = (51.7520, -1.2577)  # Carfax, central Oxford: default origin of the local frame
INS_COLUMNS = ("timestamp", "latitude", "longitude")
Placed = dict[str, list[tuple[float, float] | None]]  # per condition, per image: lat/lon or None


# ----------------------------------------------------------------------- poses
def quaternion_to_rotation(q: ArrayLike) -> NDArray:
    """3x3 rotation matrix of a quaternion ``(qw, qx, qy, qz)`` (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def camera_centre(q: ArrayLike, t: ArrayLike) -> NDArray:
    """Camera centre ``C = -R^T t`` of a world-to-camera pose (quaternion wxyz, translation)."""
    return -quaternion_to_rotation(q).T @ np.asarray(t, dtype=np.float64)


def _floats(tokens: Sequence[str], path: Path, line: int) -> NDArray:
    try:
        return np.array([float(v) for v in tokens])
    except ValueError:
        raise SemlocInputError(f"{path}:{line}: non-numeric pose value in {tokens}") from None


def _token_lines(lines: Iterable[str]) -> Iterator[tuple[int, list[str]]]:
    """(line number, tokens) of the non-empty, non-comment lines."""
    for i, text in enumerate(lines, start=1):
        tok = text.split()
        if tok and not tok[0].startswith("#"):
            yield i, tok


def _nvm_centres(path: Path, lines: Iterator[tuple[int, list[str]]]) -> list[tuple[str, NDArray]]:
    """Camera centres of the first model of an NVM file (``lines`` is past ``NVM_V3``).

    Only the camera block is read, so the (large) point block is never loaded.
    """
    try:
        count = int(next(lines)[1][0])
    except (StopIteration, ValueError):
        raise SemlocInputError(f"{path}: NVM camera count missing after the NVM_V3 line") from None
    cameras = list(islice(lines, count))
    if len(cameras) < count or any(len(tok) < 9 for _, tok in cameras):
        raise SemlocInputError(
            f"{path}: expected {count} camera lines '<name> <focal> qw qx qy qz cx cy cz ...'"
        )
    return [(tok[0], _floats(tok[6:9], path, i)) for i, tok in cameras]


def _pose_line_centres(
    path: Path, lines: Iterable[tuple[int, list[str]]]
) -> list[tuple[str, NDArray]]:
    out = []
    for i, tok in lines:
        if len(tok) == 17:  # name + row-major 4x4 camera-to-world
            centre = _floats(tok[1:], path, i).reshape(4, 4)[:3, 3]
        elif len(tok) == 8:  # name qw qx qy qz tx ty tz (world-to-camera)
            v = _floats(tok[1:], path, i)
            centre = camera_centre(v[:4], v[4:])
        else:
            raise SemlocInputError(
                f"{path}:{i}: expected 'name' + 16 matrix values or 'name qw qx qy qz tx ty tz', "
                f"got {len(tok)} fields"
            )
        out.append((tok[0], centre))
    return out


def read_pose_file(path: str | Path, camera: str = "rear") -> dict[str, NDArray]:
    """Camera centres ``{image time stamp: (x, y, z)}`` of one pose file, for ``camera`` only.

    Accepts an NVM_V3 model or a text file of ``robotcar_v2_train.txt`` lines (17
    fields) or ``name qw qx qy qz tx ty tz`` lines (8 fields); see the module docstring.
    Entries whose name has a camera folder other than ``camera`` are skipped.
    """
    path = Path(path)
    if not path.is_file():
        raise SemlocInputError(f"{path}: pose file not found")
    with path.open() as f:
        lines = _token_lines(f)
        first = next(lines, None)
        if first is None:
            raise SemlocInputError(f"{path}: empty pose file")
        if first[1][0].startswith("NVM_V3"):
            entries = _nvm_centres(path, lines)
        else:
            entries = _pose_line_centres(path, chain([first], lines))
    centres = {}
    for name, centre in entries:
        p = PurePosixPath(name.replace("\\", "/"))
        if p.parent.name in ("", ".", camera):
            centres[p.stem] = centre
    return centres


def horizontal_plane(centres: NDArray, plane_axes: tuple[int, int] | None = None) -> NDArray:
    """(n, 2) metric east/north-like coordinates of (n, 3) camera centres.

    With ``plane_axes`` the two named model axes are used as they are; otherwise the
    centres are centred and projected onto their two principal axes (the road surface).
    """
    if plane_axes is not None:
        return centres[:, list(plane_axes)]
    c = centres - centres.mean(axis=0)
    _, vectors = np.linalg.eigh(c.T @ c)  # ascending eigenvalues
    return c @ vectors[:, [2, 1]]


# ------------------------------------------------------------------------ INS
def read_ins_csv(path: str | Path) -> tuple[NDArray, NDArray, NDArray]:
    """(timestamp µs, lat, lon) of an Oxford RobotCar ``ins.csv`` / ``gps.csv``."""
    path = Path(path)
    if not path.is_file():
        raise SemlocInputError(f"{path}: INS/GPS file not found")
    try:
        df = pd.read_csv(path, usecols=lambda c: c in INS_COLUMNS)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise SemlocInputError(f"{path}: not a readable CSV file ({exc})") from None
    missing = [c for c in INS_COLUMNS if c not in df.columns]
    if missing or len(df) < 2:
        raise SemlocInputError(
            f"{path}: expected columns {', '.join(INS_COLUMNS)} and at least 2 rows"
            + (f"; missing {', '.join(missing)}" if missing else "")
        )
    values = df[list(INS_COLUMNS)].apply(pd.to_numeric, errors="coerce").to_numpy(np.float64)
    bad = np.isnan(values).any(axis=1)
    if bad.any():
        raise SemlocInputError(
            f"{path}: non-numeric or empty values in rows {np.flatnonzero(bad)[:5].tolist()}"
        )
    return values[:, 0], values[:, 1], values[:, 2]


# --------------------------------------------------------------------- reader
def _camera_folder(images: Path, condition: str, camera: str) -> Path:
    for folder in (images / condition / camera, images / condition / condition / camera):
        if folder.is_dir():
            return folder
    raise SemlocInputError(f"{images / condition / camera}: image folder not found")


def _conditions(images: Path, requested: Sequence[str] | None, reference: str) -> list[str]:
    if not images.is_dir():
        raise SemlocInputError(f"{images}: image folder not found")
    found = sorted(
        (p.name for p in images.iterdir() if p.is_dir()),
        key=lambda c: (CONDITIONS.index(c) if c in CONDITIONS else len(CONDITIONS), c),
    )
    conditions = list(requested) if requested is not None else found
    if reference not in conditions:
        raise SemlocInputError(
            f"{images}: reference condition {reference!r} not among {conditions}"
        )
    return [reference] + [c for c in conditions if c != reference]


def read_robotcar_seasons(
    root: str | Path,
    conditions: Sequence[str] | None = None,
    reference: str = REFERENCE,
    camera: str = "rear",
    pose_files: Sequence[str | Path] | None = None,
    ins_files: Mapping[str, str | Path] | None = None,
    origin: tuple[float, float] = OXFORD,
    plane_axes: tuple[int, int] | None = None,
) -> GeoImageTable:
    """Read RobotCar Seasons images of ``conditions`` (default: every folder under images/).

    Positions come from ``ins_files`` when given, else from the camera centres of the
    pose files (``pose_files``, default the release's NVM model and v2 training poses).
    Unposed images are dropped; a condition left without images is skipped with a
    warning, or is an error when it was requested explicitly or is the reference.
    """
    root = require_dataset_dir(root)
    images = root / "images"
    names = _conditions(images, conditions, reference)
    listed = {c: list_images(_camera_folder(images, c, camera)) for c in names}
    if ins_files is not None:
        placed = _place_by_ins(listed, ins_files)
    else:
        placed = _place_by_poses(root, listed, pose_files, camera, origin, plane_axes)
    records = []
    for cond in names:
        kept = [(p, ll) for p, ll in zip(listed[cond], placed[cond], strict=True) if ll is not None]
        if not kept:
            message = f"{root}: no {camera} image of condition {cond!r} has a position"
            if conditions is not None or cond == reference:
                raise SemlocInputError(message)
            log.warning("%s; condition skipped", message)
            continue
        if len(kept) < len(listed[cond]):
            dropped = len(listed[cond]) - len(kept)
            log.warning("%s: %d %s images without a position dropped", root, dropped, cond)
        role = "database" if cond == reference else "query"
        for frame, (p, (lat, lon)) in enumerate(kept):
            records.append(
                {
                    "path": relative_posix(p, root),
                    "traversal": cond,
                    "role": role,
                    "lat": lat,
                    "lon": lon,
                    "frame": frame,
                    "timestamp": p.stem,
                    "condition": cond,
                }
            )
    return GeoImageTable.from_records(records, root=root, source=str(root))


def _place_by_ins(listed: dict[str, list[Path]], ins_files: Mapping[str, str | Path]) -> Placed:
    placed: Placed = {}
    for cond, paths in listed.items():
        if cond not in ins_files:
            raise SemlocInputError(f"ins_files has no INS/GPS csv for condition {cond!r}")
        t, lat, lon = read_ins_csv(ins_files[cond])
        stamps = np.array([_stamp(p) for p in paths])
        la, lo, inside = interpolate_track(t, lat, lon, stamps)
        placed[cond] = [(a, b) if ok else None for a, b, ok in zip(la, lo, inside, strict=True)]
    return placed


def _stamp(path: Path) -> float:
    try:
        return float(path.stem)
    except ValueError:
        raise SemlocInputError(f"{path}: file name is not a microsecond time stamp") from None


def _place_by_poses(
    root: Path,
    listed: dict[str, list[Path]],
    pose_files: Sequence[str | Path] | None,
    camera: str,
    origin: tuple[float, float],
    plane_axes: tuple[int, int] | None,
) -> Placed:
    if pose_files is None:
        pose_files = [root / f for f in DEFAULT_POSE_FILES if (root / f).is_file()]
        if not pose_files:
            raise SemlocInputError(
                f"{root}: no pose file found (looked for {', '.join(DEFAULT_POSE_FILES)}); "
                "pass pose_files= or ins_files="
            )
    centres: dict[str, NDArray] = {}
    for f in pose_files:
        centres.update(read_pose_file(f, camera))
    posed = [
        (c, i, centres[p.stem])
        for c, ps in listed.items()
        for i, p in enumerate(ps)
        if p.stem in centres
    ]
    placed: Placed = {c: [None] * len(ps) for c, ps in listed.items()}
    if not posed:
        return placed
    xy = horizontal_plane(np.array([c for _, _, c in posed]), plane_axes)
    latlon = enu_to_wgs84(xy[:, 0], xy[:, 1], *origin)
    for (cond, i, _), (lat, lon) in zip(posed, latlon, strict=True):
        placed[cond][i] = (float(lat), float(lon))
    return placed
