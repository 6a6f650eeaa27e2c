"""Concatenated descriptors [SD ‖ LD] per image, the input of Hybrid-VL_FL (thesis Section 3.5.2).

The feature-level fusion network (Fig. 3.16) does not see images: it sees, for each
image, the concatenation of descriptors that earlier models wrote with ``semloc
extract`` (thesis: SD 16K of SD-VL_Learnt ‖ LD 16K of LD-VL_NetVLAD after PCA from
32K). Each method has a folder of stores, one ``<traversal>.npy/.json`` per
traversal; :class:`ConcatenatedDescriptors` matches a table's rows to store rows by
image path and concatenates the methods in folder order. :class:`DescriptorDataset`
serves them with the image datasets' contract, ``{"image": (D,) tensor, "index": i}``,
so :class:`~semloc.callbacks.RetrievalValidation` and the retrieval task steps work
unchanged; its :meth:`DescriptorDataset.read` returns the photograph, for the
retrieval grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from semloc.data.descriptor_store import DescriptorStore, store_files
from semloc.data.images import load_rgb
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError


class ConcatenatedDescriptors:
    """Rows of several descriptor-store folders, concatenated per image in folder order.

    Args:
        folders: one folder per method (e.g. ``[sd, ld]``), each holding the stores
            ``<traversal>.npy/.json`` written by ``semloc extract``.
    """

    def __init__(self, folders: Sequence[str | Path]) -> None:
        if not folders:
            raise SemlocInputError("descriptor_stores: give at least one store folder")
        self.folders = [Path(f) for f in folders]
        self._stores: dict[tuple[Path, str], tuple[DescriptorStore, dict[str, int]]] = {}

    def _store(self, folder: Path, traversal: str) -> tuple[DescriptorStore, dict[str, int]]:
        """The store of ``traversal`` in ``folder`` and its path -> row map (opened once)."""
        key = (folder, traversal)
        if key not in self._stores:
            npy, _ = store_files(folder / traversal)
            if not npy.is_file():
                raise SemlocInputError(
                    f"{npy}: no descriptor store for traversal {traversal!r} "
                    f"(write it with `semloc extract ... --out {folder}`)"
                )
            store = DescriptorStore.open(npy)
            self._stores[key] = (store, {p: i for i, p in enumerate(store.paths)})
        return self._stores[key]

    def _method_rows(self, folder: Path, table: GeoImageTable) -> np.ndarray:
        """(n, d) descriptors of one method for the rows of ``table``, in table order."""
        chunks, order = [], []
        for traversal, rows in table.df.groupby("traversal", sort=False).groups.items():
            store, row_of = self._store(folder, str(traversal))
            paths = table.df.loc[rows, "path"]
            missing = [p for p in paths if p not in row_of]
            if missing:
                raise SemlocInputError(
                    f"{store.path}: no row for {len(missing)} image(s) of {table.source}, "
                    f"e.g. {missing[0]!r}: re-extract the store for this table"
                )
            chunks.append(np.asarray(store.vectors[[row_of[p] for p in paths]], np.float32))
            order.append(np.asarray(rows))
        stacked = np.concatenate(chunks)
        out = np.empty_like(stacked)
        out[np.argsort(np.concatenate(order), kind="stable")] = stacked
        return out

    def vectors(self, table: GeoImageTable) -> np.ndarray:
        """(n, D) float32 [method 1 ‖ method 2 ‖ ...] descriptors of ``table``'s rows."""
        if not len(table):
            raise SemlocInputError(f"{table.source}: no rows to look up descriptors for")
        return np.concatenate([self._method_rows(f, table) for f in self.folders], axis=1)


class DescriptorDataset(Dataset):
    """Rows of a table as ``{"image": (D,) float tensor, "index": row}`` samples."""

    def __init__(self, table: GeoImageTable, vectors: np.ndarray) -> None:
        if len(vectors) != len(table):
            raise SemlocInputError(f"{len(vectors)} descriptor rows for {len(table)} images")
        self.table = table
        self.vectors = torch.from_numpy(np.ascontiguousarray(vectors, dtype=np.float32))

    def __len__(self) -> int:
        return len(self.table)

    def read(self, index: int) -> np.ndarray:
        """The (H, W, 3) uint8 photograph of row ``index`` (for retrieval grids)."""
        return load_rgb(self.table.resolve(self.table.df["path"].iloc[index]))

    def __getitem__(self, index: int) -> dict[str, torch.Tensor | int]:
        return {"image": self.vectors[index], "index": index}
