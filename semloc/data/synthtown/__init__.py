"""SynthTown: the embedded, procedural, geo-tagged street-scene dataset with exact labels.

``generate(preset, out)`` writes a dataset (see :mod:`.dataset` for the layout)
and returns its :class:`~semloc.data.table.GeoImageTable`;
``save_contact_sheets(table, out_dir)`` draws one overview image per traversal.

The names are imported when first used (PEP 562), so that reading the preset names
(``semloc --help``: :data:`PRESET_NAMES`) does not import the renderer and its
dependencies.
"""

from __future__ import annotations

from semloc import lazy_attributes

_HOMES = {
    "CAMVID_CLASSES": "semloc.data.palette",
    "CAMVID_PALETTE": "semloc.data.palette",
    "save_contact_sheets": "semloc.data.synthtown.contact_sheet",
    "generate": "semloc.data.synthtown.dataset",
    "PRESETS": "semloc.data.synthtown.presets",
    "TRAVERSAL_NAMES": "semloc.data.synthtown.presets",
}
__all__ = sorted([*_HOMES, "PRESET_NAMES"])

PRESET_NAMES = ("default", "small", "tiny")
"""The keys of ``PRESETS``, for the command line's ``--preset`` choices: ``presets.py``
builds the presets from the city layout, whose import (numpy and the object builders)
``semloc --help`` and ``semloc localize`` would otherwise pay (tested equal)."""


__getattr__ = lazy_attributes(__name__, _HOMES)
