"""SynthTown output folders (``manifest.csv`` + ``<traversal>/rgb|labels``), for symmetry.

The generator already writes a :class:`GeoImageTable` manifest, so reading one is
:meth:`GeoImageTable.load` with the folder check every reader does.
"""

from __future__ import annotations

from pathlib import Path

from semloc.data.readers.common import require_dataset_dir
from semloc.data.table import GeoImageTable


def read_synthtown(root: str | Path, check_files: bool = True) -> GeoImageTable:
    """Load ``<root>/manifest.csv`` (paths relative to ``root``), checking the files exist."""
    return GeoImageTable.load(require_dataset_dir(root) / "manifest.csv", check_files=check_files)
