"""Zoo bundles on disk: written atomically, pinned by ``SHA256SUMS``, read without running code.

A bundle is a folder (docs/architecture.md, "Zoo bundle") of plain files and folders. Its
``SHA256SUMS`` lists every other file in the ``sha256sum`` format (``<hex>  <relative
path>``), so ``sha256sum -c SHA256SUMS`` checks it too. :func:`verify_bundle` runs before
anything of a bundle is read: a symbolic link or special file anywhere below the root, a
file that ``SHA256SUMS`` does not list, and a changed, truncated or missing file are each
refused with a :class:`~semloc.errors.SemlocInputError` naming the path, so that every byte
a bundle's loader reads lies inside the bundle and is checksummed. A nested bundle (the
model bundles of a localizer) is listed by the enclosing ``SHA256SUMS`` too, its own
``SHA256SUMS`` included. A model card pins the bundle as a whole by the sha256 of its
``SHA256SUMS`` (:func:`bundle_digest`).

The descriptions a loader reads (``model.yaml``, ``localizer.yaml``) are checked field by
field with :func:`semloc.errors.check_fields` before anything is built from them.

Only data formats are read (safetensors, ``yaml.safe_load``, JSON, ``.npy`` without
pickles, faiss indexes, PNG/JPEG), never pickles or code.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from typing import Any

import yaml

from semloc.errors import Check, SemlocInputError
from semloc.io import atomic_dir, read_mapping, sha256_file, write_text_atomic

SUMS_FILE = "SHA256SUMS"
_SHA256_HEX = frozenset("0123456789abcdef")


def is_sha256(text: object) -> bool:
    """Whether ``text`` is a lowercase hex sha256 digest, as ``sha256sum`` writes it."""
    return isinstance(text, str) and len(text) == 64 and set(text) <= _SHA256_HEX


def bundle_files(folder: Path) -> set[str]:
    """Relative POSIX paths of the files below ``folder``, found from directory entries alone.

    Nothing is opened or followed: a symbolic link anywhere below the root (to a file or a
    folder) and anything but a regular file or folder (a fifo, a device) are refused, so
    that no path of the bundle can lead outside it or block a reader.
    """
    found: set[str] = set()
    pending = [folder]
    while pending:
        current = pending.pop()
        try:
            entries = sorted(os.scandir(current), key=lambda e: e.name)
        except OSError as exc:
            reason = exc.strerror
            raise SemlocInputError(f"{current}: unreadable bundle folder ({reason})") from None
        for entry in entries:
            path = Path(entry.path)
            if entry.is_symlink():
                raise SemlocInputError(
                    f"{path}: symbolic link (to {os.readlink(path)!r}) inside the bundle; a bundle "
                    "holds plain files only, so that nothing outside it is ever read"
                )
            if entry.is_dir(follow_symlinks=False):
                pending.append(path)
            elif entry.is_file(follow_symlinks=False):
                found.add(path.relative_to(folder).as_posix())
            else:
                raise SemlocInputError(f"{path}: neither a regular file nor a folder; not a bundle")
    return found


def write_checksums(folder: Path) -> None:
    """Write ``folder/SHA256SUMS`` over every other file below ``folder``, sorted by path."""
    files = sorted(bundle_files(folder) - {SUMS_FILE})
    lines = [f"{sha256_file(folder / name)}  {name}\n" for name in files]
    write_text_atomic(folder / SUMS_FILE, "".join(lines))


def read_checksums(folder: Path) -> dict[str, str]:
    """``relative path -> sha256`` of a bundle's ``SHA256SUMS``; paths may not leave the bundle."""
    sums = folder / SUMS_FILE
    if not sums.is_file():
        raise SemlocInputError(f"{sums}: not found: {folder} is not a zoo bundle")
    entries: dict[str, str] = {}
    for number, line in enumerate(sums.read_text(encoding="utf-8").splitlines(), 1):
        digest, sep, name = line.partition("  ")
        rel = PurePosixPath(name)
        if not sep or not is_sha256(digest) or rel.is_absolute() or ".." in rel.parts or not name:
            raise SemlocInputError(f"{sums}: line {number} is not '<sha256>  <relative path>'")
        entries[rel.as_posix()] = digest
    return entries


def verify_bundle(folder: str | os.PathLike, required: Iterable[str] = ()) -> dict[str, str]:
    """Check the whole bundle before any of it is used.

    In this order: no symbolic link or special file below the root
    (:func:`bundle_files`, before any file is read); every file below the root listed in
    ``SHA256SUMS`` (a stray file is refused, not ignored); ``required``, the files the
    caller will read, listed too, so that no unchecked file is ever read; every listed
    file present with its checksum. Raises :class:`SemlocInputError` naming the first
    offending path. Returns the checksums.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise SemlocInputError(f"{folder}: zoo bundle not found (expected a folder)")
    files = bundle_files(folder)
    sums = read_checksums(folder)
    strays = sorted(files - set(sums) - {SUMS_FILE})
    if strays:
        raise SemlocInputError(
            f"{folder / strays[0]}: not listed in {folder / SUMS_FILE}; a bundle holds only the "
            "files it lists (remove the file or re-export the bundle)"
        )
    unlisted = [name for name in required if name not in sums]
    if unlisted:
        raise SemlocInputError(f"{folder / SUMS_FILE}: does not list {', '.join(unlisted)}")
    for name, digest in sums.items():
        path = folder / name
        if name not in files:
            raise SemlocInputError(f"{path}: missing from the bundle (listed in {SUMS_FILE})")
        if sha256_file(path) != digest:
            raise SemlocInputError(
                f"{path}: checksum mismatch ({path.stat().st_size} bytes): the file was changed "
                f"or truncated after export; refusing to load it (re-export or re-fetch)"
            )
    return sums


def bundle_digest(folder: str | os.PathLike) -> str:
    """The sha256 that pins a whole bundle: that of its ``SHA256SUMS`` file."""
    return sha256_file(Path(folder) / SUMS_FILE)


def bundle_size(folder: str | os.PathLike) -> int:
    """Bytes of every file of a bundle, ``SHA256SUMS`` included."""
    folder = Path(folder)
    return sum((folder / name).stat().st_size for name in [*read_checksums(folder), SUMS_FILE])


def check_bundle_target(target: Path) -> None:
    """Refuse ``target`` as a bundle's folder when it exists and is neither a bundle nor an
    empty folder (what :func:`writing_bundle` checks; a long build checks it first too)."""
    foreign = target.exists() and not (target / SUMS_FILE).is_file()
    if foreign and (not target.is_dir() or any(target.iterdir())):
        raise SemlocInputError(
            f"{target}: exists and is not a zoo bundle; choose a new or empty folder"
        )


@contextmanager
def writing_bundle(target: str | os.PathLike) -> Iterator[Path]:
    """Yield an empty temporary folder; on success checksum it and rename it to ``target``.

    An existing bundle at ``target`` is replaced; any other non-empty file or folder is
    refused, so an export never deletes something that is not a bundle.
    """
    target = Path(target)
    check_bundle_target(target)
    with atomic_dir(target) as tmp:
        yield tmp
        write_checksums(tmp)


def plain(obj: Any) -> Any:
    """``obj`` as plain JSON data (tuples to lists, other objects to strings)."""
    return json.loads(json.dumps(obj, default=str))


def write_yaml(path: Path, obj: Any) -> None:
    """Write plain data as YAML (key order kept)."""
    write_text_atomic(path, yaml.safe_dump(plain(obj), sort_keys=False, allow_unicode=True))


SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
"""``yaml.safe_load``'s loader, in C where PyYAML was built with libyaml (several times
faster: part of every bundle load)."""


def read_yaml(path: Path, what: str, required: Iterable[str] = ()) -> dict[str, Any]:
    """A YAML mapping with the ``required`` keys, read by the safe loader (which builds no
    objects), or a one-line error naming ``path``."""

    def safe_load(text: str) -> Any:
        return yaml.load(text, Loader=SAFE_LOADER)

    return read_mapping(path, what, required, safe_load, (yaml.YAMLError,), "YAML")


SHA256: Check = (is_sha256, "a lowercase hex sha256 digest")
