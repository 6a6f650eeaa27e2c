"""SynthTown: the embedded, procedural, geo-tagged street-scene dataset with exact labels.

``generate(preset, out)`` writes a dataset (see :mod:`.generate` for the layout)
and returns its :class:`~semloc.data.table.GeoImageTable`;
``save_contact_sheets(table, out_dir)`` draws one overview image per traversal.
"""

from semloc.data.palette import CAMVID_CLASSES, CAMVID_PALETTE
from semloc.data.synthtown.contact_sheet import save_contact_sheets
from semloc.data.synthtown.generate import generate
from semloc.data.synthtown.presets import PRESETS, TRAVERSAL_NAMES

__all__ = [
    "CAMVID_CLASSES",
    "CAMVID_PALETTE",
    "PRESETS",
    "TRAVERSAL_NAMES",
    "generate",
    "save_contact_sheets",
]
