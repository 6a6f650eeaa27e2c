"""torch.hub entry points of the semloc model zoo: one per model card, named after the card
with ``-`` as ``_``, built from the cards when torch.hub imports this file (a new card needs
no change here)::

    model = torch.hub.load("path/to/semloc", "netvlad_ld_synthtown_tiny", source="local")
    model.describe(["query.png"])  # (1, 768) float32 descriptors, preprocessed as in training

A model card's entry point returns ``semloc.zoo.load(card)`` (a ``ZooModel`` in eval mode), a
localizer card's ``semloc.zoo.Localizer.load(card)``; each one's docstring, which
``torch.hub.help`` prints, is its card's description. Cards and bundles are found as
``semloc zoo`` finds them (docs/zoo.md): ``$SEMLOC_ZOO``, ``$SEMLOC_HOME``. Every other
name here starts with ``_``, so that ``torch.hub.list`` shows only the entry points.
"""

from collections.abc import Callable as _Callable

from semloc.zoo.cards import Card as _Card
from semloc.zoo.cards import list_cards as _list_cards

# What torch.hub checks (importlib.util.find_spec) before calling an entry point: the import
# names of the packages that loading and running the zoo's models use (versions:
# pyproject.toml).
dependencies = [
    "torch",
    "torchvision",
    "numpy",
    "PIL",
    "cv2",
    "yaml",
    "safetensors",
    "albumentations",
    "segmentation_models_pytorch",
    "faiss",
    "pandas",
]


def _entry_point(card: _Card) -> _Callable[[], object]:
    """The entry point of ``card``: loads it (verified, from the card's own folder of cards),
    documented by the card's description and what it returns."""
    zoo = card.path.parent
    if card.data["task"] == "localizer":

        def entry() -> object:
            from semloc.zoo import Localizer

            return Localizer.load(card.name, zoo)

        returns = (
            f"semloc.zoo.Localizer.load({card.name!r}): ``.localize(image)`` gives the "
            "estimated position, the top matches and each method's own list"
        )
    else:

        def entry() -> object:
            from semloc.zoo import load

            return load(card.name, zoo)

        returns = (
            f"semloc.zoo.load({card.name!r}), in eval mode: ``.describe(images)`` gives the "
            "(B, D) float32 descriptors of images (paths, PIL images, uint8 arrays, [0, 1] "
            "tensors)"
        )
    entry.__name__ = entry.__qualname__ = card.name.replace("-", "_")
    entry.__doc__ = (
        f"{card.data['description']}\n\nReturns {returns}. The whole card: "
        f"``semloc zoo info {card.name}``.\n"
    )
    return entry


globals().update({entry.__name__: entry for entry in map(_entry_point, _list_cards())})
