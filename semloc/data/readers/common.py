"""Helpers shared by the dataset readers: folder checks, image listing, track interpolation,
CSV cells, name filters and tables of explicit ground truth.

Every reader lists images the same way (extensions ``.jpg``, ``.jpeg``, ``.png``, any
case, sorted by name) and reports problems the same way, so that "no images" or
"folder missing" read alike whatever the dataset format.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from semloc.data.table import GeoImageTable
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


def read_csv_strings(path: Path, required: Sequence[str]) -> pd.DataFrame:
    """The cells of the CSV ``path`` as strings exactly as written (empty cells are ``""``).

    Text is kept as is (no float round trip, ``NA`` stays ``NA``) so that names built
    from cells match the files; :func:`csv_numbers` converts numeric columns. Raises
    :class:`SemlocInputError` naming the file when it is missing, unreadable or lacks
    one of the ``required`` columns.
    """
    if not path.is_file():
        raise SemlocInputError(f"{path}: CSV file not found")
    try:
        df = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        reason = " ".join(str(exc).split())  # pandas' messages may span lines
        raise SemlocInputError(f"{path}: not a readable CSV file ({reason})") from None
    df.columns = [str(c).strip() for c in df.columns]
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise SemlocInputError(
            f"{path}: missing column(s) {', '.join(missing)} (required: {', '.join(required)})"
        )
    return df


def csv_numbers(
    df: pd.DataFrame, column: str, path: Path, integer: bool = False, optional: bool = False
) -> NDArray:
    """Column ``column`` of a :func:`read_csv_strings` frame as float64 (int64 if ``integer``).

    With ``optional`` an empty cell is NaN (not allowed with ``integer``); any other cell
    that is not a finite number (an integer) raises naming ``path``, the line (the header
    is line 1) and the text.
    """
    text = df[column].str.strip()
    values = pd.to_numeric(text, errors="coerce").to_numpy(dtype=np.float64)
    bad = ~np.isfinite(values)
    if optional and not integer:
        bad &= (text != "").to_numpy()
    if integer:
        bad |= np.isfinite(values) & (values != np.round(values))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        kind = "an integer" if integer else "a number"
        raise SemlocInputError(f"{path}:{i + 2}: field {column!r} is not {kind}: {text.iloc[i]!r}")
    return values.astype(np.int64) if integer else values


def select_names(
    available: Sequence[str], wanted: str | Iterable[str] | None, what: str, where: Path
) -> list[str]:
    """``available`` when ``wanted`` is None, else ``wanted`` (one name or several) in its order.

    Raises :class:`SemlocInputError` naming ``where`` when ``wanted`` is empty or names
    a ``what`` (e.g. "cities") that is not available.
    """
    if wanted is None:
        return list(available)
    names = [wanted] if isinstance(wanted, str) else list(wanted)
    unknown = [n for n in names if n not in available]
    if unknown or not names:
        raise SemlocInputError(
            f"{where}: {what} {unknown or names} not found; available: {', '.join(available)}"
        )
    return names


def explicit_positives_table(
    root: Path,
    queries: Sequence[Path],
    refs: Sequence[Path],
    positives: Mapping[int, Iterable[int]],
) -> GeoImageTable:
    """The table of a place-recognition set without positions and with index ground truth.

    ``refs`` become traversal ``ref`` (role database), ``queries`` traversal ``query``;
    ``frame`` is the index in each list, lat/lon are NaN, and ``positives``
    {query index: [ref indices]} becomes the table's {query path: [ref paths]} (a query
    without an entry has no positive).
    """
    q_paths = [relative_posix(p, root) for p in queries]
    r_paths = [relative_posix(p, root) for p in refs]
    records = [
        {"path": p, "traversal": trav, "role": role, "frame": i, "lat": np.nan, "lon": np.nan}
        for trav, role, paths in (("ref", "database", r_paths), ("query", "query", q_paths))
        for i, p in enumerate(paths)
    ]
    by_path = {p: [r_paths[j] for j in positives.get(i, ())] for i, p in enumerate(q_paths)}
    return GeoImageTable.from_records(records, root=root, positives=by_path, source=str(root))
