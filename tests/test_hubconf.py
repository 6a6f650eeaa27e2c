"""hubconf.py: torch.hub lists, documents and loads every zoo card.

torch 2.14's ``torch.hub.list`` and ``torch.hub.help`` take only a GitHub repository
("owner/name:ref", no ``source="local"``); they read its copy in the hub cache when it is
there, so this checkout is placed there as ``semloc/semloc:main`` and they run offline over
its hubconf.py, as for a user who loads semloc from GitHub. ``torch.hub.load`` takes the
checkout itself (``source="local"``).
"""

from pathlib import Path

import pytest
import torch

from semloc.zoo import Localizer, ZooModel, load
from semloc.zoo.cards import REPO_ZOO, list_cards

REPO = Path(__file__).resolve().parents[1]
GITHUB = "semloc/semloc:main"
TINY = "netvlad-ld-synthtown-tiny"


@pytest.fixture
def hub_cache(tmp_path, monkeypatch) -> str:
    """A torch.hub cache (``$TORCH_HOME/hub``) holding this checkout as :data:`GITHUB`."""
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    (tmp_path / "hub").mkdir()
    (tmp_path / "hub" / GITHUB.replace("/", "_").replace(":", "_")).symlink_to(REPO)
    return GITHUB


def test_hub_list_shows_one_entry_point_per_card(hub_cache):
    expected = {card.name.replace("-", "_") for card in list_cards()}
    assert TINY.replace("-", "_") in expected
    assert set(torch.hub.list(hub_cache, trust_repo=True, verbose=False)) == expected


def test_hub_help_prints_each_cards_description(hub_cache):
    for card in list_cards():
        doc = torch.hub.help(hub_cache, card.name.replace("-", "_"), trust_repo=True)
        assert doc.startswith(card.data["description"]) and card.name in doc


def test_hub_load_gives_the_zoo_model_and_its_descriptors():
    model = torch.hub.load(str(REPO), TINY.replace("-", "_"), source="local")
    assert isinstance(model, ZooModel) and not model.training
    image = next((REPO_ZOO / "samples").glob("*.png"))
    assert torch.equal(model.describe(image), load(TINY).describe(image))


def test_hub_load_of_a_localizer_card_gives_the_localizer():
    localizer = torch.hub.load(str(REPO), "localizer_synthtown_small", source="local")
    assert isinstance(localizer, Localizer)


def test_hub_load_of_an_unknown_name_is_torch_hubs_error():
    with pytest.raises(RuntimeError, match="Cannot find callable netvlad_tiny in hubconf"):
        torch.hub.load(str(REPO), "netvlad_tiny", source="local")
