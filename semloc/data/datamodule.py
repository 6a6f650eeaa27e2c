"""GeoDataModule: the one LightningDataModule shared by every semloc task.

It reads a dataset (any reader), applies the geographic split (thesis Section 3.4:
disjoint train / val / test along the route, with a guard gap), and serves:
- the train split's database and query images for the descriptor cache of the
  hard-negative miner, and images by row index for mined training tuples;
- validation / test loaders as ``[database_loader, query_loader]`` (dataloader
  index 0 = database, 1 = queries), which the retrieval-validation callback embeds.
``modality`` picks the network input: RGB photographs (LD-VL) or colour-coded
semantic masks (SD-VL).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import lightning as L
import torch
from torch.utils.data import DataLoader

from semloc.data.datasets import GeoImageDataset, Modality, build_transform
from semloc.data.readers import read_dataset
from semloc.data.splits import assign_geographic_splits
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError

SPLITS = ("train", "val", "test")


class GeoDataModule(L.LightningDataModule):
    """Geo-tagged images of one dataset, split geographically, for training and retrieval.

    Args:
        root: dataset folder (or manifest.csv) readable by :func:`read_dataset`.
        format: reader name; detected from the layout when None.
        modality: ``rgb`` or ``segmentation`` (colour-coded masks).
        mask_dir: predicted masks for ``segmentation`` (ground-truth labels when None).
        image_size: network input (height, width).
        batch_size: training tuples per step (thesis: 4).
        eval_batch_size: images per step when embedding.
        num_workers: DataLoader worker processes for image loading.
        query_traversals: restrict queries to these traversals (all when None).
        resplit: recompute the geographic split even if the table has one.
        split_gap_m: guard gap between splits (at least the negative threshold).
        split_variant: which split variant (thesis: average over at least two).
        augment: photometric augmentation of training RGB images.
        generate: a SynthTown preset to generate into ``root`` when it does not exist
            (Lightning's ``prepare_data``), so a config runs on a fresh clone.
        generate_seed: seed of that generation.
    """

    def __init__(
        self,
        root: str,
        format: str | None = None,
        modality: Modality = "rgb",
        mask_dir: str | None = None,
        image_size: tuple[int, int] = (120, 160),
        batch_size: int = 4,
        eval_batch_size: int = 32,
        num_workers: int = 0,
        query_traversals: Sequence[str] | None = None,
        resplit: bool = False,
        split_gap_m: float = 25.0,
        split_variant: int = 0,
        augment: bool = False,
        generate: str | None = None,
        generate_seed: int = 0,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.root = Path(root)
        self.tables: dict[str, tuple[GeoImageTable, GeoImageTable]] = {}

    # ---------------------------------------------------------------- set-up
    def prepare_data(self) -> None:
        """Generate the configured SynthTown preset into ``root`` if it is missing."""
        if self.hparams.generate and not (self.root / "manifest.csv").is_file():
            from semloc.data.synthtown import generate

            generate(self.hparams.generate, self.root, seed=self.hparams.generate_seed)

    def load_table(self) -> GeoImageTable:
        """The dataset's table with the configured geographic split assigned."""
        hp = self.hparams
        table = read_dataset(self.root, format=hp.format)
        if hp.query_traversals:
            unknown = set(hp.query_traversals) - set(table.traversals)
            if unknown:
                raise SemlocInputError(
                    f"{table.source}: query_traversals {sorted(unknown)} not in {table.traversals}"
                )
            keep = (table.df["role"] == "database") | table.df["traversal"].isin(
                hp.query_traversals
            )
            table = table.subset(keep.to_numpy())
        if hp.resplit or (table.df["split"] == "").all():
            table = assign_geographic_splits(table, gap_m=hp.split_gap_m, variant=hp.split_variant)
        return table

    def setup(self, stage: str | None = None) -> None:
        """Read the table once and cut it into (database, queries) per split."""
        if self.tables:
            return
        table = self.load_table()
        for split in SPLITS:
            rows = table.df["split"] == split
            if not rows.any():
                continue
            sub = table.subset(rows.to_numpy())
            if not {"database", "query"} <= set(sub.df["role"]):
                raise SemlocInputError(
                    f"{table.source}: split {split!r} needs both database and query images"
                )
            self.tables[split] = (sub.select(role="database"), sub.select(role="query"))
        if "train" not in self.tables or "val" not in self.tables:
            raise SemlocInputError(f"{table.source}: needs non-empty train and val splits")

    def split(self, name: str) -> tuple[GeoImageTable, GeoImageTable]:
        """(database, queries) tables of split ``name``."""
        if name not in self.tables:
            raise SemlocInputError(f"{self.root}: no {name!r} split (have {sorted(self.tables)})")
        return self.tables[name]

    # ------------------------------------------------------------- datasets
    def dataset(self, table: GeoImageTable, train: bool = False) -> GeoImageDataset:
        """Images of ``table`` in the configured modality (augmented when ``train``)."""
        hp = self.hparams
        transform = build_transform(
            tuple(hp.image_size), augment=train and hp.augment, modality=hp.modality
        )
        return GeoImageDataset(table, transform, hp.modality, hp.mask_dir)

    def loader(self, table: GeoImageTable) -> DataLoader:
        """An ordered, un-augmented loader of ``table`` for embedding."""
        return DataLoader(
            self.dataset(table),
            batch_size=self.hparams.eval_batch_size,
            shuffle=False,
            num_workers=self.hparams.num_workers,
        )

    def retrieval_loaders(self, split: str) -> list[DataLoader]:
        """``[database_loader, query_loader]`` of a split."""
        database, queries = self.split(split)
        return [self.loader(database), self.loader(queries)]

    def train_dataloader(self) -> DataLoader:
        """Shuffled batches of training-query row indices; the task mines their tuples."""
        _, queries = self.split("train")
        return DataLoader(
            torch.arange(len(queries)), batch_size=self.hparams.batch_size, shuffle=True
        )

    def val_dataloader(self) -> list[DataLoader]:
        return self.retrieval_loaders("val")

    def test_dataloader(self) -> list[DataLoader]:
        return self.retrieval_loaders("test")
