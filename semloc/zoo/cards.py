"""Model cards: ``semloc/zoo/model_cards/<name>.yaml``, one per published model, and
where its bundle lives.

The cards are package data (:data:`CARDS_DIR`): a wheel of semloc carries them, so
``semloc zoo list`` works in any installation; ``$SEMLOC_ZOO`` (or ``--zoo``) names
another cards folder. A card says what the model is, what it was trained on and how (the
training config), what it scores, its size and sha256, and where its bundle is, with one
or both of:

- ``weights.path``: a folder relative to the card, for the small demo models kept in the
  repository under ``zoo/bundles/`` (``../../../zoo/bundles/<name>`` from the packaged
  cards);
- ``weights.url``: a ``.tar.gz`` of the bundle's files, for large models, with its
  ``weights.archive_sha256``, checked before unpacking.

A card's bundle is the first of (:meth:`Card.bundle_folder`):

1. the ``weights.path`` folder, when it holds a bundle (a checkout or an editable
   install);
2. ``$SEMLOC_HOME/zoo/<name>/`` (:func:`home_dir`), when it holds one: where
   :func:`fetch` unpacks a URL bundle, and where the user of an installed wheel, which
   carries no bundle, places a path card's bundle;
3. none yet: a URL card is fetched into that folder (``semloc zoo fetch``); for a path
   card the error says where to place it.

``sha256`` pins the bundle wherever it is found: it is the sha256 of the bundle's
``SHA256SUMS``, checked whenever a model is loaded by name.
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
from semloc.io import HOME_ENV, atomic_dir, home_dir
from semloc.zoo.bundle import SUMS_FILE, bundle_digest, bundle_size, read_yaml, verify_bundle

ZOO_ENV = "SEMLOC_ZOO"
CARDS_DIR = Path(__file__).resolve().parent / "model_cards"
"""The packaged cards: the default cards folder, and where the build scripts write cards."""
REPO_ZOO = Path(__file__).resolve().parents[2] / "zoo"
"""The repository's ``zoo/`` folder (``bundles/``, ``samples/``): only in a checkout."""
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
    """The folder of the cards: ``zoo``, else ``$SEMLOC_ZOO``, else :data:`CARDS_DIR`."""
    return Path(zoo or os.environ.get(ZOO_ENV) or CARDS_DIR)


def bundle_fields(bundle: Path, weights_format: str) -> dict[str, Any]:
    """The ``weights`` (a ``path`` relative to a card in :data:`CARDS_DIR`, POSIX, and the
    ``format`` in words), ``sha256`` and ``size`` entries of a card for the bundle folder
    ``bundle``, as the build scripts write them."""
    return {
        "weights": {
            "path": Path(os.path.relpath(bundle.resolve(), CARDS_DIR)).as_posix(),
            "format": weights_format,
        },
        "sha256": bundle_digest(bundle),
        "size": bundle_size(bundle),
    }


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

    @property
    def path_folder(self) -> Path | None:
        """The ``weights.path`` folder (relative to the card); None for a URL-only card."""
        path = self.data["weights"].get("path")
        return None if path is None else (self.path.parent / path).resolve()

    @property
    def home_folder(self) -> Path:
        """``$SEMLOC_HOME/zoo/<name>``: where the bundle goes once fetched or placed."""
        return home_dir() / "zoo" / self.name

    def bundle_folder(self) -> Path:
        """Where the bundle is: the ``weights.path`` folder when it holds a bundle, else
        :attr:`home_folder` (where it is, or goes once fetched or placed)."""
        local = self.path_folder
        if local is not None and (local / SUMS_FILE).is_file():
            return local
        return self.home_folder

    def summary(self) -> dict[str, Any]:
        """What ``semloc zoo list --json`` prints for this card (``bundle``: the folder
        found, or None while it is neither next to the card nor in ``$SEMLOC_HOME``)."""
        keys = ("name", "task", "size", "sha256", "metrics")
        folder = self.bundle_folder()
        found = str(folder) if (folder / SUMS_FILE).is_file() else None
        return {key: self.data[key] for key in keys} | {
            "weights": self.data["weights"],
            "bundle": found,
        }


def read_card(path: Path) -> Card:
    """A validated card: the keys, a name matching the file, a path or url (or both)."""
    data = read_yaml(path, "model card", CARD_KEYS)
    if data["name"] != path.stem:
        raise SemlocInputError(f"{path}: name {data['name']!r} must match the file name")
    weights = data["weights"]
    if not isinstance(weights, dict) or not {"path", "url"} & set(weights):
        raise SemlocInputError(f"{path}: weights must give a path, a url or both")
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


def _missing(card: Card) -> SemlocInputError:
    """The one-line error for a card whose bundle is nowhere yet: fetch it (URL card), or
    place it in ``$SEMLOC_HOME/zoo/<name>/`` (path card: an installed wheel has none)."""
    home, source = card.home_folder, card.path_folder
    if card.url is not None or source is None:
        return SemlocInputError(
            f"{home}: bundle of {card.name} not found (run `semloc zoo fetch {card.name}`)"
        )
    if source.is_relative_to(REPO_ZOO.parent):  # a packaged card: the repository's copy
        source_name = f"{source.relative_to(REPO_ZOO.parent).as_posix()} of the semloc repository"
    else:
        source_name = str(source)
    return SemlocInputError(
        f"{card.name}: bundle not found; place it in {home}/ (${HOME_ENV}/zoo/{card.name}/), "
        f"e.g. a copy of {source_name}"
    )


def resolve_bundle(name_or_path: str | os.PathLike, zoo: str | os.PathLike | None = None) -> Path:
    """The bundle folder of a path or a card name (a card's bundle must match its sha256)."""
    path = Path(name_or_path)
    if path.is_dir():
        return path
    card = find_card(str(name_or_path), zoo)
    folder = card.bundle_folder()
    if not (folder / SUMS_FILE).is_file():
        raise _missing(card)
    check_digest(card, folder)
    return folder


def fetch(
    name: str, zoo: str | os.PathLike | None = None, timeout: float = FETCH_TIMEOUT_S
) -> Path:
    """Make the bundle of card ``name`` available locally, verified, and return its folder.

    A bundle already there (next to the card, or in ``$SEMLOC_HOME/zoo/<name>``) is only
    verified. Otherwise the archive of a URL card is downloaded (``timeout`` seconds
    without data abort it), checked against ``archive_sha256``, unpacked into
    ``$SEMLOC_HOME/zoo/<name>`` with tarfile's ``data`` filter (no links out, no devices,
    no absolute paths) and verified; a path card's error says where to place its bundle.
    """
    card = find_card(name, zoo)
    folder = card.bundle_folder()
    if (folder / SUMS_FILE).is_file():
        verify_bundle(folder)
        check_digest(card, folder)
        return folder
    if card.url is None:
        raise _missing(card)
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        work = tempfile.TemporaryDirectory(dir=folder.parent, prefix=f".{card.name}.")
    except OSError as exc:
        raise SemlocInputError(f"{folder.parent}: cache folder not writable ({exc})") from None
    with work:
        archive = Path(work.name) / "bundle.tar.gz"
        digest = _download(card.url, archive, timeout, folder)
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


def _download(url: str, target: Path, timeout: float, folder: Path) -> str:
    """Stream ``url`` into ``target``; its sha256. Any network failure is one line, saying
    where to unpack the archive by hand (``folder``)."""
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
            f"unpack it into {folder} (${HOME_ENV}/zoo/{folder.name})"
        ) from None
    return sha.hexdigest()


def _unpack(archive: Path, folder: Path, url: str) -> None:
    try:
        with tarfile.open(archive, "r:gz") as tar:
            tar.extractall(folder, filter="data")
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise SemlocInputError(f"{url}: not a readable .tar.gz bundle ({exc})") from None
