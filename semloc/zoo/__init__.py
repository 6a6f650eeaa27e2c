"""Model zoo: export trained models as bundles, load them for inference, localize images.

- :func:`load` (``semloc.zoo.model``): a model bundle or card name -> a model in eval mode
  with its preprocessing attached (``model.describe(images)``);
- :class:`Localizer` (``semloc.zoo.localizer``): a localizer bundle (segmentation + LD + SD
  models, fusion settings, the prior map's descriptors, indexes and table) ->
  ``Localizer.load(bundle).localize(image)``;
- :func:`describe_semantic` (``semloc.zoo.semantic``): RGB images -> SD descriptors with a
  segmentation bundle and an SD bundle (segment, colour-code, describe), the SD branch of
  the localizer;
- :func:`export_checkpoint`, :func:`export_network` (``semloc.zoo.export``) and
  :func:`export_localizer` (``semloc.zoo.localizer``) write bundles;
- ``semloc.zoo.cards``: the model cards (package data, ``semloc/zoo/model_cards/``) and
  where their bundles are (``zoo/bundles/`` of a checkout, ``$SEMLOC_HOME/zoo/``).

Names are imported on first use, so that ``import semloc.zoo`` (and the CLI) stays light.
"""

from __future__ import annotations

from semloc import lazy_attributes

_EXPORTS = {
    "load": "semloc.zoo.model",
    "ZooModel": "semloc.zoo.model",
    "SegmentationModel": "semloc.zoo.model",
    "describe_semantic": "semloc.zoo.semantic",
    "export_checkpoint": "semloc.zoo.export",
    "export_network": "semloc.zoo.export",
    "Localizer": "semloc.zoo.localizer",
    "export_localizer": "semloc.zoo.localizer",
}
__all__ = sorted(_EXPORTS)


__getattr__ = lazy_attributes(__name__, _EXPORTS)
