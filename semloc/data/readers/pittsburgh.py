"""NetVLAD's ``dbStruct`` files: Pittsburgh 250k / 30k and Tokyo 24/7 (Arandjelovic et al. 2016).

NetVLAD ships each split as a MATLAB v5 .mat file (``pitts30k_{train,val,test}.mat``,
``pitts250k_{train,val,test}.mat``, ``tokyo247.mat``, ``tokyoTM_{train,val}.mat``)
holding one 1x1 struct ``dbStruct``; the fields read are::

    whichSet     'train' | 'val' | 'test'      -> the table's ``split`` (else empty)
    dbImage      N-cell of database image paths, e.g. '000/000000_pitch1_yaw1.jpg'
    utmDb        2 x N UTM easting (row 1) and northing (row 2), metres
    qImage       M-cell of query image paths
    utmQ         2 x M UTM easting / northing
    numImages    N, numQueries M               (optional; checked when present)
    posDistThr   the positive distance threshold in metres (25 in NetVLAD's sets)

(``posDistSqThr``, ``nonTrivPosDistSqThr`` and Tokyo TM's time stamps are not read.)
The table has no place for a threshold: :func:`read_db_struct` returns ``posDistThr``
(``pos_dist_thr``) to pass on as the positive radius of training or evaluation.

Positions are UTM of the zone ``utm_zone`` (``"17T"``, the default, for Pittsburgh;
``"54S"`` for Tokyo): number 1..60 and latitude band letter C..X (N and above are the
northern hemisphere), converted with :func:`semloc.geo.utm_to_wgs84`.

Images: ``dbImage`` paths are relative to ``<images_root>/<database_dir>``, ``qImage``
paths to ``<images_root>/<queries_dir>``. ``images_root`` defaults to the folder read,
or for a .mat path to the .mat's folder (its parent when that folder is ``datasets/``,
the pytorch-NetVlad layout ``<root>/datasets/pitts30k_test.mat``). ``database_dir``
defaults to ``images`` when that folder exists (NetVLAD's MATLAB layout), else the
root; ``queries_dir`` to the first existing of ``queries_real`` (Pittsburgh as
released), ``queries``, ``query`` (Tokyo 24/7), else the root.

Given a folder, the .mat is the one ``pitts*.mat`` / ``tokyo*.mat`` in it or in its
``datasets/`` subfolder, or among several the one named ``*_<split>.mat``. Traversals
are ``database`` and ``query``, ``frame`` is the index in the struct's list.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from semloc.data.readers.common import relative_posix
from semloc.data.readers.malaga import load_mat
from semloc.data.readers.utm_filenames import ZONE_LETTERS
from semloc.data.table import SPLITS, GeoImageTable
from semloc.errors import SemlocInputError
from semloc.geo import utm_to_wgs84

MAT_NAME = re.compile(r"^(pitts|tokyo).*\.mat$", re.IGNORECASE)
STRUCT = "dbStruct"
REQUIRED_FIELDS = ("dbImage", "utmDb", "qImage", "utmQ")
QUERY_FOLDERS = ("queries_real", "queries", "query")


@dataclass(frozen=True)
class DbStruct:
    """The fields of a NetVLAD ``dbStruct`` read by :func:`read_db_struct`.

    ``utm_db`` / ``utm_q`` are (n, 2) arrays of easting, northing in metres;
    ``pos_dist_thr`` is None when the struct has no ``posDistThr``.
    """

    which_set: str
    db_image: list[str]
    utm_db: NDArray
    q_image: list[str]
    utm_q: NDArray
    pos_dist_thr: float | None


def netvlad_mats(folder: Path) -> list[Path]:
    """The ``pitts*.mat`` / ``tokyo*.mat`` files of ``folder`` and of ``folder/datasets``."""
    return sorted(
        p
        for d in (folder, folder / "datasets")
        if d.is_dir()
        for p in d.iterdir()
        if MAT_NAME.match(p.name) and p.is_file()
    )


def _strings(value: object, path: Path, name: str) -> list[str]:
    out = []
    for cell in np.asarray(value, dtype=object).reshape(-1):
        text = np.asarray(cell).reshape(-1)
        if text.dtype.kind != "U" or text.size != 1:
            raise SemlocInputError(
                f"{path}: {STRUCT} field {name!r}: expected a cell array of strings"
            )
        out.append(str(text[0]).strip())
    return out


def _utm(value: object, n: int, path: Path, name: str) -> NDArray:
    try:
        utm = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        utm = np.empty((0,))
    if utm.shape != (2, n) or not np.isfinite(utm).all():
        raise SemlocInputError(
            f"{path}: {STRUCT} field {name!r}: expected a finite 2 x {n} array "
            f"(easting; northing), got shape {utm.shape}"
        )
    return utm.T


def _scalar(value: object, path: Path, name: str) -> float:
    try:
        number = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        number = np.empty((0,))
    if number.size != 1 or not np.isfinite(number[0]):
        raise SemlocInputError(f"{path}: {STRUCT} field {name!r}: expected one number")
    return float(number[0])


def read_db_struct(path: str | Path) -> DbStruct:
    """The ``dbStruct`` of a NetVLAD .mat file, every field read checked against the others.

    Raises :class:`SemlocInputError` naming the file (and field) when it is missing or
    unreadable, has no 1x1 ``dbStruct``, lacks a field, or a field has the wrong shape.
    """
    path = Path(path)
    if not path.is_file():
        raise SemlocInputError(f"{path}: NetVLAD dbStruct .mat file not found")
    data = load_mat(path)
    struct = data.get(STRUCT)
    names = getattr(getattr(struct, "dtype", None), "names", None)
    if struct is None or names is None or struct.size != 1:
        found = ", ".join(data) or "none"
        raise SemlocInputError(
            f"{path}: expected a 1x1 struct {STRUCT!r} (NetVLAD format, MATLAB v5/v7); "
            f"variables: {found}"
        )
    missing = [f for f in REQUIRED_FIELDS if f not in names]
    if missing:
        raise SemlocInputError(
            f"{path}: {STRUCT} lacks field(s) {', '.join(missing)} (has: {', '.join(names)})"
        )
    record = struct.reshape(-1)[0]
    db_image = _strings(record["dbImage"], path, "dbImage")
    q_image = _strings(record["qImage"], path, "qImage")
    for field, images in (("numImages", db_image), ("numQueries", q_image)):
        count = _scalar(record[field], path, field) if field in names else len(images)
        if count != len(images):
            raise SemlocInputError(
                f"{path}: {STRUCT} field {field!r} is {count:g} "
                f"but the image list has {len(images)} entries"
            )
    which = np.asarray(record["whichSet"] if "whichSet" in names else []).reshape(-1)
    return DbStruct(
        which_set=str(which[0]).strip() if which.size else "",
        db_image=db_image,
        utm_db=_utm(record["utmDb"], len(db_image), path, "utmDb"),
        q_image=q_image,
        utm_q=_utm(record["utmQ"], len(q_image), path, "utmQ"),
        pos_dist_thr=_scalar(record["posDistThr"], path, "posDistThr")
        if "posDistThr" in names
        else None,
    )


def parse_utm_zone(zone: str) -> tuple[int, bool]:
    """``(zone number, northern)`` of a zone such as ``"17T"``; raises when malformed."""
    m = re.fullmatch(r"\s*(\d{1,2})\s*([A-Za-z])\s*", zone)
    number, letter = (int(m[1]), m[2].upper()) if m else (0, "")
    if not 1 <= number <= 60 or letter not in ZONE_LETTERS:
        raise SemlocInputError(
            f"utm_zone {zone!r}: expected a zone number 1..60 and a latitude band letter C..X, "
            "e.g. '17T' (Pittsburgh) or '54S' (Tokyo)"
        )
    return number, letter >= "N"


def _mat_file(folder: Path, split: str) -> Path:
    mats = netvlad_mats(folder)
    if len(mats) > 1:
        mats = [p for p in mats if p.stem.lower().endswith(f"_{split}")]
    if len(mats) != 1:
        found = ", ".join(p.name for p in netvlad_mats(folder)) or "none"
        raise SemlocInputError(
            f"{folder}: expected one pitts*.mat / tokyo*.mat (in it or in datasets/), or one "
            f"named *_{split}.mat; found {found} (pass the .mat file itself)"
        )
    return mats[0]


def _subfolder(root: Path, given: str | None, candidates: tuple[str, ...]) -> Path:
    if given is not None:
        return root / given
    return next((root / c for c in candidates if (root / c).is_dir()), root)


def read_pittsburgh(
    path: str | Path,
    utm_zone: str = "17T",
    images_root: str | Path | None = None,
    database_dir: str | None = None,
    queries_dir: str | None = None,
    split: str = "test",
    check_files: bool = True,
) -> GeoImageTable:
    """Read a NetVLAD ``dbStruct`` .mat (or the folder holding it) into a table.

    ``split`` picks ``*_<split>.mat`` among several files of a folder; ``database_dir``
    and ``queries_dir`` are relative to ``images_root`` (defaults: module docstring).
    With ``check_files`` every listed image must exist (the error names the first
    missing one).
    """
    path = Path(path)
    if path.is_dir():
        mat, default_root = _mat_file(path, split), path
    else:
        mat = path
        default_root = path.parent.parent if path.parent.name == "datasets" else path.parent
    db = read_db_struct(mat)
    number, northern = parse_utm_zone(utm_zone)
    root = Path(images_root) if images_root is not None else default_root
    split_value = db.which_set if db.which_set in SPLITS else ""
    records = []
    for traversal, names, utm, folder in (
        ("database", db.db_image, db.utm_db, _subfolder(root, database_dir, ("images",))),
        ("query", db.q_image, db.utm_q, _subfolder(root, queries_dir, QUERY_FOLDERS)),
    ):
        lat, lon = utm_to_wgs84(utm[:, 0], utm[:, 1], number, northern=northern)
        records += [
            {
                "path": relative_posix(folder / name, root),
                "traversal": traversal,
                "role": traversal,
                "lat": la,
                "lon": lo,
                "frame": i,
                "split": split_value,
            }
            for i, (name, la, lo) in enumerate(zip(names, lat, lon, strict=True))
        ]
    table = GeoImageTable.from_records(records, root=root, source=str(mat))
    if check_files:
        table.check_files()
    return table
