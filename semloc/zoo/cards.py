"""Model cards: ``zoo/<name>.yaml``, one per published model, and where its bundle lives.

A card says what the model is, what it was trained on and how (the training config),
what it scores, its size and sha256, and where its bundle is: ``weights.path`` (a
folder relative to the card, for the small demo models kept in the repository) or
``weights.url`` (a ``.tar.gz`` of the bundle's files, for large models; fetched into
the cache ``$SEMLOC_CACHE`` or ``~/.cache/semloc/zoo``). ``sha256`` pins the bundle:
it is the sha256 of the bundle's ``SHA256SUMS``, checked whenever a model is loaded
by name; a URL card also gives ``weights.archive_sha256``, checked before unpacking.
The zoo folder is ``$SEMLOC_ZOO``, else the repository's ``zoo/``.
"""

from __future__ import annotations

import hashlib
import os
import tarfile
import tempfile
import urllib.error
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from semloc.errors import SemlocInputError
from semloc.io import atomic_dir
from semloc.zoo.bundle import SUMS_FILE, bundle_digest, read_yaml, verify_bundle

ZOO_ENV, CACHE_ENV = "SEMLOC_ZOO", "SEMLOC_CACHE"
REPO_ZOO = Path(__file__).resolve().parents[2] / "zoo"
CARD_KEYS = (
    "name",
    "task",
    "description",
    "data",
    "training",
    "metrics",
    "weights",
    "sha256",
    "size",
)
FETCH_TIMEOUT_S = 10.0
_DOWNLOAD_CHUNK = 1 << 20


def zoo_dir(zoo: str | os.PathLike | None = None) -> Path:
    """The folder of the cards: ``zoo``, else ``$SEMLOC_ZOO``, else the repository's ``zoo/``."""
    return Path(zoo or os.environ.get(ZOO_ENV) or REPO_ZOO)


def cache_dir() -> Path:
    """Where fetched bundles are unpacked: ``$SEMLOC_CACHE`` or ``~/.cache/semloc/zoo``."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "semloc" / "zoo")


@dataclass(frozen=True)
class Card:
    """One model card (``data`` is the YAML mapping, ``path`` its file)."""

    path: Path
    data: dict[str, Any]

    @property
    def name(self) -> str:
        return str(self.data["name"])

    @property
    def url(self) -> str | None:
        return self.data["weights"].get("url")

    def bundle_folder(self) -> Path:
        """Where the bundle is (a repository folder) or goes once fetched (the cache)."""
        if self.url is not None:
            return cache_dir() / self.name
        return (self.path.parent / self.data["weights"]["path"]).resolve()

    def summary(self) -> dict[str, Any]:
        """What ``semloc zoo list --json`` prints for this card."""
        keys = ("name", "task", "size", "sha256", "metrics")
        return {key: self.data[key] for key in keys} | {"weights": self.data["weights"]}


def read_card(path: Path) -> Card:
    """A validated card: the keys, a name matching the file, exactly one of path / url."""
    data = read_yaml(path, "model card", CARD_KEYS)
    if data["name"] != path.stem:
        raise SemlocInputError(f"{path}: name {data['name']!r} must match the file name")
    weights = data["weights"]
    if not isinstance(weights, dict) or ("path" in weights) == ("url" in weights):
        raise SemlocInputError(f"{path}: weights must give exactly one of path or url")
    if "url" in weights and "archive_sha256" not in weights:
        raise SemlocInputError(f"{path}: a weights url needs its archive_sha256")
    return Card(path, data)


def list_cards(zoo: str | os.PathLike | None = None) -> list[Card]:
    """Every card of the zoo folder, by name."""
    folder = zoo_dir(zoo)
    if not folder.is_dir():
        raise SemlocInputError(f"{folder}: zoo folder not found")
    return [read_card(p) for p in sorted(folder.glob("*.yaml"))]


def find_card(name: str, zoo: str | os.PathLike | None = None) -> Card:
    """The card called ``name``, or an error listing the names there are."""
    cards = list_cards(zoo)
    for card in cards:
        if card.name == name:
            return card
    names = ", ".join(c.name for c in cards) or "none"
    raise SemlocInputError(
        f"{name}: neither a bundle folder nor a model card in {zoo_dir(zoo)} (cards: {names})"
    )


def check_digest(card: Card, folder: Path) -> None:
    """Refuse a bundle that is not the one its card pins."""
    digest = bundle_digest(folder)
    if digest != card.data["sha256"]:
        raise SemlocInputError(
            f"{folder / SUMS_FILE}: sha256 {digest} does not match {card.data['sha256']} "
            f"given by {card.path}"
        )


def resolve_bundle(name_or_path: str | os.PathLike, zoo: str | os.PathLike | None = None) -> Path:
    """The bundle folder of a path or a card name (a card's bundle must match its sha256)."""
    path = Path(name_or_path)
    if path.is_dir():
        return path
    card = find_card(str(name_or_path), zoo)
    folder = card.bundle_folder()
    if not (folder / SUMS_FILE).is_file():
        hint = f"run `semloc zoo fetch {card.name}`" if card.url else "the repository copy is gone"
        raise SemlocInputError(f"{folder}: bundle of {card.name} not found ({hint})")
    check_digest(card, folder)
    return folder


def fetch(
    name: str, zoo: str | os.PathLike | None = None, timeout: float = FETCH_TIMEOUT_S
) -> Path:
    """Make the bundle of card ``name`` available locally, verified, and return its folder.

    A repository bundle is only verified. A URL bundle already in the cache is kept
    when it verifies; otherwise the archive is downloaded (``timeout`` seconds without
    data abort it), checked against ``archive_sha256``, unpacked with tarfile's
    ``data`` filter (no links out, no devices, no absolute paths) and verified.
    """
    card = find_card(name, zoo)
    folder = card.bundle_folder()
    if card.url is None or (folder / SUMS_FILE).is_file():
        verify_bundle(folder)
        check_digest(card, folder)
        return folder
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        work = tempfile.TemporaryDirectory(dir=folder.parent, prefix=f".{card.name}.")
    except OSError as exc:
        raise SemlocInputError(f"{folder.parent}: cache folder not writable ({exc})") from None
    with work:
        archive = Path(work.name) / "bundle.tar.gz"
        digest = _download(card.url, archive, timeout)
        if digest != card.data["weights"]["archive_sha256"]:
            raise SemlocInputError(
                f"{card.url}: downloaded archive has sha256 {digest}, {card.path} says "
                f"{card.data['weights']['archive_sha256']}"
            )
        with atomic_dir(folder) as tmp:
            _unpack(archive, tmp, card.url)
            verify_bundle(tmp)
            check_digest(card, tmp)
    return folder


def _download(url: str, target: Path, timeout: float) -> str:
    """Stream ``url`` into ``target``; its sha256. Any network failure is one line."""
    sha = hashlib.sha256()
    try:
        with urllib.request.urlopen(url, timeout=timeout) as response, target.open("wb") as f:
            while chunk := response.read(_DOWNLOAD_CHUNK):
                sha.update(chunk)
                f.write(chunk)
    except (urllib.error.URLError, TimeoutError, OSError, ValueError) as exc:
        reason = getattr(exc, "reason", exc)
        raise SemlocInputError(
            f"{url}: download failed ({reason}); offline? fetch it on a connected machine and "
            f"unpack it into {cache_dir()} (or set ${CACHE_ENV})"
        ) from None
    return sha.hexdigest()


def _unpack(archive: Path, folder: Path, url: str) -> None:
    try:
        with tarfile.open(archive, "r:gz") as tar:
            tar.extractall(folder, filter="data")
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise SemlocInputError(f"{url}: not a readable .tar.gz bundle ({exc})") from None
