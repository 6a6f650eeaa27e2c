"""Atomic file writing: nothing a user wrote is ever left half-written.

Every output is written to a temporary file in the destination folder and then
renamed over the target (``os.replace`` is atomic on POSIX), so an interrupted
job leaves either the old file or the new one, never a truncated one. A disk that
fills up on the way is one line naming the output and the space there is
(:func:`no_space`), with the temporary removed and the old output kept.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import itertools
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from semloc.errors import SemlocInputError

NO_SPACE_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
HOME_ENV = "SEMLOC_HOME"


def home_dir() -> Path:
    """semloc's own cache folder: ``$SEMLOC_HOME``, else ``$XDG_CACHE_HOME/semloc``, else
    ``~/.cache/semloc`` (zoo bundles, the inference plans measured on this machine)."""
    if home := os.environ.get(HOME_ENV):
        return Path(home)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "semloc"


def _megabytes(size: int) -> str:
    return f"{size / 1e6:.1f} MB"


def no_space(target: str | os.PathLike, needed: int | None = None) -> SemlocInputError:
    """The one-line error for a write of ``target`` that the disk (or quota) had no room
    for: the path, the space the step needs when known, the space free there."""
    target = Path(target)
    folder = next((p for p in (target.parent, *target.parents) if p.exists()), Path("."))
    free = _megabytes(shutil.disk_usage(folder).free)
    need = f"needs {_megabytes(needed)}, " if needed is not None else ""
    return SemlocInputError(f"{target}: no space left on device ({need}{free} free in {folder})")


@contextmanager
def space_checked(target: str | os.PathLike, needed: int | None = None) -> Iterator[None]:
    """Turn a full disk (ENOSPC, EDQUOT) met while writing ``target`` into :func:`no_space`."""
    try:
        yield
    except OSError as exc:
        if exc.errno in NO_SPACE_ERRNOS:
            raise no_space(target, needed) from None
        raise


def reserve(file: str | os.PathLike, size: int, target: str | os.PathLike) -> None:
    """Allocate the first ``size`` bytes of ``file`` on disk now (``posix_fallocate``), so
    that a memory map over it can never meet a full disk: writing through a map to blocks
    the disk has not got is a SIGBUS, not an error. A filesystem without ``fallocate``
    gets a free-space check instead. ``target`` names the output in the error."""
    with space_checked(target, size), open(file, "r+b") as f:
        try:
            os.posix_fallocate(f.fileno(), 0, size)
        except OSError as exc:
            if exc.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
                raise
            if shutil.disk_usage(Path(file).parent).free < size:
                raise no_space(target, size) from None


def _process_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# mkstemp/mkdtemp create private (0600/0700) files; outputs get the usual umask modes
_UMASK = _process_umask()
FILE_MODE, DIR_MODE = 0o666 & ~_UMASK, 0o777 & ~_UMASK


@contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``target``; rename it onto ``target`` on success."""
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as exc:
        raise SemlocInputError(
            f"{target.parent}: output folder not writable ({exc.strerror})"
        ) from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        with space_checked(target):
            yield tmp_path
        os.chmod(tmp_path, FILE_MODE)
        os.replace(tmp_path, target)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


@contextmanager
def atomic_dir(target: str | os.PathLike) -> Iterator[Path]:
    """Yield an empty temporary folder next to ``target``; on success it replaces ``target``.

    For outputs made of several files (faiss indexes, zoo bundles). An existing
    ``target`` is moved aside before the rename and deleted after, so an interruption
    leaves the old folder, the new one, or the old one under a hidden
    ``.<name>.old.*`` name, never a half-written folder. On error the temporary
    folder is deleted and ``target`` is left as it was.
    """
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    except OSError as exc:
        raise SemlocInputError(
            f"{target.parent}: output folder not writable ({exc.strerror or exc})"
        ) from None
    try:
        with space_checked(target):
            yield tmp
        os.chmod(tmp, DIR_MODE)
        _replace_dir(tmp, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _replace_dir(new: Path, target: Path) -> None:
    """Rename ``new`` onto ``target``, moving an existing ``target`` aside first.

    Writers of the same ``target`` at the same time (threads, processes) may rename their
    folder onto it between these two renames, or move it aside first: then whatever is
    there now is moved aside too and the rename retried, so the last writer wins, none
    fails, and every folder moved aside is deleted."""
    aside = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.", dir=target.parent))
    try:
        for attempt in itertools.count():
            with contextlib.suppress(FileNotFoundError):  # absent, or another writer's aside
                os.replace(target, aside / str(attempt))
            try:
                os.replace(new, target)
                return
            except OSError as exc:  # another writer's folder arrived in between
                if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                    raise
    finally:
        shutil.rmtree(aside, ignore_errors=True)


@contextlib.contextmanager
def _preparing_folder(path: Path) -> Iterator[None]:
    """An OSError while the block creates or writes the output folder ``path`` becomes one
    line: a full disk naming its free space, anything else "not writable"."""
    try:
        yield
    except OSError as exc:
        if exc.errno in NO_SPACE_ERRNOS:
            raise no_space(path) from None
        raise SemlocInputError(
            f"{path}: output folder not writable ({exc.strerror or exc})"
        ) from None


def ensure_writable_dir(path: Path) -> Path:
    """Create ``path`` if needed and prove it is writable, or raise a one-line error."""
    with _preparing_folder(path):
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".semloc-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    return path


def guard_output(
    path: str | os.PathLike, marker: str | tuple[str, ...], what: str, empty_ok: bool = True
) -> Path:
    """``path``, if a folder output may replace what is there: nothing, an empty folder
    (unless ``empty_ok`` is False), or a folder holding ``marker`` (or one of several),
    the sidecar that semloc writes into every such output (an index folder's
    ``index.json``), so semloc wrote it. Anything else (a file, a dataset, any other
    folder) is a one-line error naming ``path``: a command never deletes what it did not
    write. ``what`` names the output (``an index folder``).

    The folder is read with one listing, so that a concurrent writer replacing it between
    two looks cannot make a semloc output look foreign."""
    target = Path(path)
    markers = (marker,) if isinstance(marker, str) else marker
    try:
        names: list[str] | None = os.listdir(target)
    except FileNotFoundError:
        return target
    except NotADirectoryError:
        names = None
    if names is not None and ((empty_ok and not names) or set(markers) & set(names)):
        return target
    advice = "choose a new or empty folder" if empty_ok else "move it away or choose another output"
    raise SemlocInputError(f"{target}: exists and is not {what} (no {markers[0]}); {advice}")


OUTPUT_MARKER = ".semloc-output"
"""The marker file of a folder that a semloc command created as its output (``evaluate``,
``extract``, ``pipeline``, ``map build``'s work folder): what lets a rerun replace the files
semloc wrote there, and refuses any folder of the user's (:func:`claim_output_dir`)."""


def claim_output_dir(
    path: str | os.PathLike, what: str, legacy: tuple[str, ...] = (), empty_ok: bool = True
) -> Path:
    """``path`` as a command's output folder: created with :data:`OUTPUT_MARKER` inside, or
    an existing folder that holds the marker (semloc's, from an earlier run), an empty one
    (unless ``empty_ok`` is False) or one with a ``legacy`` sidecar (semloc's outputs
    written before the marker existed). A folder of anything else is refused in one line
    (:func:`guard_output`): a command writes only into folders it made, so it never
    overwrites or deletes a file of the user's. A folder that cannot be written, or a full
    disk, is one line too."""
    target = guard_output(path, (OUTPUT_MARKER, *legacy), what, empty_ok)
    with _preparing_folder(target):
        target.mkdir(parents=True, exist_ok=True)
        marker = target / OUTPUT_MARKER
        if not marker.is_file():
            marker.write_text(f"semloc output: {what}\n", encoding="utf-8")
    return target


def guard_output_file(path: str | os.PathLike, suffixes: Iterable[str], what: str) -> Path:
    """``path``, if a file output (``what``, e.g. ``a results JSON file``) may be written
    there: its suffix is one of ``suffixes`` and it is not a folder (an existing file of
    that kind is replaced). Else a one-line error naming ``path``."""
    target = Path(path)
    if target.is_dir():
        raise SemlocInputError(f"{target}: is a folder; {what} must be a file path")
    allowed = tuple(suffixes)
    if target.suffix.lower() not in allowed:
        raise SemlocInputError(
            f"{target}: {what} must end in {' or '.join(allowed)}, got {target.suffix or 'none'}"
        )
    return target


def write_bytes_atomic(target: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``target`` atomically."""
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(target: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``target`` atomically."""
    write_bytes_atomic(target, text.encode("utf-8"))


def json_text(obj: Any, indent: int | None = None) -> str:
    """``obj`` as strict JSON, for the answers commands print, serve and write: a NaN or
    infinite number is a ``ValueError`` (a bug to fix), never Python's default ``NaN`` /
    ``Infinity`` tokens, which are not JSON and which other parsers refuse."""
    return json.dumps(obj, indent=indent, allow_nan=False)


def write_json_atomic(target: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented, key-sorted JSON to ``target`` atomically."""
    write_text_atomic(target, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def write_with_atomic(target: str | os.PathLike, writer: Callable[[Path], None]) -> None:
    """Call ``writer(tmp_path)`` and rename the result onto ``target``.

    For libraries that want a path (``PIL.Image.save``, ``matplotlib.savefig``).
    The temporary file keeps the target's suffix so format detection works.
    """
    target = Path(target)
    with atomic_path(target) as tmp:
        real_tmp = tmp.with_suffix(target.suffix)
        try:
            writer(real_tmp)
            os.replace(real_tmp, tmp)
        finally:
            if real_tmp.exists():
                real_tmp.unlink()


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes (zoo bundles' ``SHA256SUMS``, stored local features)."""
    with Path(path).open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def read_mapping(
    path: str | os.PathLike,
    what: str,
    required: Iterable[str],
    loads: Callable[[str], Any],
    errors: tuple[type[Exception], ...],
    kind: str,
) -> dict:
    """A mapping parsed by ``loads`` (raising one of ``errors`` on bad text) with the
    ``required`` keys, or a one-line error naming ``path`` and the ``kind`` of file."""
    path = Path(path)
    if not path.is_file():
        raise SemlocInputError(f"{path}: {what} not found")
    caught: tuple[type[Exception], ...] = (UnicodeDecodeError, *errors)
    try:
        data = loads(path.read_text(encoding="utf-8"))
    except caught as exc:
        reason = " ".join(str(exc).split())
        raise SemlocInputError(f"{path}: not a readable {kind} {what} ({reason})") from None
    if not isinstance(data, dict):
        raise SemlocInputError(f"{path}: {what} must be a {kind} object")
    missing = [key for key in required if key not in data]
    if missing:
        raise SemlocInputError(f"{path}: {what} lacks {', '.join(missing)}")
    return data


def read_json_sidecar(path: str | os.PathLike, what: str, required: tuple[str, ...]) -> dict:
    """A JSON object with the ``required`` keys, or a one-line error naming ``path``."""
    return read_mapping(path, what, required, json.loads, (json.JSONDecodeError,), "JSON")
