"""GeoDataModule: the one LightningDataModule shared by every semloc task.

It reads a dataset (any reader), applies the geographic split (thesis Section 3.4:
disjoint train / val / test along the route, with a guard gap), and serves:
- ``train_on="tuples"`` (place recognition): the train split's database and query
  images for the descriptor cache of the hard-negative miner, and images by row
  index for mined training tuples;
- ``train_on="places"`` (the GSV-Cities recipe of MixVPR and BoQ): batches of
  ``places_per_batch`` places x ``images_per_place`` images of the train rows (every
  traversal and role), each sample carrying its ``place`` (:mod:`semloc.data.places`);
- ``train_on="labelled_images"`` (segmentation, thesis Section 3.2): shuffled,
  jointly augmented (image, label map) batches of the train rows with a ``label_path``;
- validation / test loaders, each with a ROLE (:meth:`GeoDataModule.loader_roles`):
  ``database`` and ``queries`` where the split has place-recognition ground truth
  (the retrieval-validation callback embeds and scores them), then ``labelled``
  (image + label map) in ``labelled_images`` mode where the split has labels. So a
  CamVid fit has only ``labelled`` loaders, and a SynthTown segmentation fit reports
  mIoU and downstream recall@5 from one validation pass. A table with neither splits
  nor lat/lon (explicit ``positives``, e.g. VPR-Bench) is evaluated whole: it is both
  the val and the test split, scored by its positives (a fit, or ``resplit``, asks for
  a geographic cut, which is refused without lat/lon);
- predict loaders (``semloc predict``): every image, one ordered loader per traversal.
``modality`` picks the network input: RGB photographs (LD-VL), colour-coded
semantic masks (SD-VL), or ``descriptors``: per image, the concatenation of the
descriptor stores in ``descriptor_stores`` (the [SD ‖ LD] input of Hybrid-VL_FL,
thesis Section 3.5.2, see :mod:`semloc.data.descriptor_data`), served as
``{"image": (D,) tensor, "index"}`` by the same loaders. Only in that modality may
``train_queries_from`` add the val queries to the training queries (Section 3.5.2).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal, cast

import lightning as L
import numpy as np
import torch
from lightning.fabric.utilities.data import AttributeDict
from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler
from torch.utils.data import DataLoader, Dataset, Sampler

from semloc.data.augment import photometric_steps
from semloc.data.datasets import (
    GeoImageDataset,
    LabelledImageDataset,
    build_joint_transform,
    build_transform,
)
from semloc.data.descriptor_data import ConcatenatedDescriptors, DescriptorDataset
from semloc.data.loading import AUTO, Workers, loader_options
from semloc.data.places import PlaceBatchSampler, PlaceLabelled, cut_places
from semloc.data.readers import read_dataset
from semloc.data.splits import assign_geographic_splits, route_positions
from semloc.data.table import GeoImageTable
from semloc.errors import (
    FINITE_NON_NEGATIVE,
    FINITE_POSITIVE,
    IMAGE_SIZE,
    Check,
    SemlocInputError,
    check_fields,
    either,
    integer,
    one_of,
)

SPLITS = ("train", "val", "test")
EVALUATION_SPLITS = ("val", "test")
DATA_RANGES: dict[str, Check] = {
    "image_size": IMAGE_SIZE,
    "batch_size": integer(1),
    "eval_batch_size": integer(1),
    "num_workers": either(integer(0), one_of(AUTO)),
    "split_gap_m": FINITE_NON_NEGATIVE,
    "split_variant": integer(0),
    "places_per_batch": integer(2),
    "images_per_place": integer(2),
    "place_radius_m": FINITE_POSITIVE,
    "place_spacing_m": FINITE_POSITIVE,
}
"""Checked when the datamodule is built: one line naming the field."""
DATABASE, QUERIES, LABELLED = "database", "queries", "labelled"
RETRIEVAL_ROLES = (DATABASE, QUERIES)
TrainOn = Literal["tuples", "places", "labelled_images"]
TRAIN_ON = ("tuples", "places", "labelled_images")
RETRIEVAL_TRAINING = ("tuples", "places")
"""The ``train_on`` modes of place recognition: their splits need database and queries."""
DataModality = Literal["rgb", "segmentation", "descriptors"]


def augmentation_seed() -> int:
    """The seed of the augmentations: torch's initial seed, which ``seed_everything``
    (the fit config's ``seed_everything``) sets. albumentations 2.x draws from its own
    generator, which no global seed reaches, so it is seeded explicitly."""
    return torch.initial_seed() % 2**32


def reseed_worker(worker_id: int) -> None:
    """DataLoader ``worker_init_fn``: give each worker's augmentation its own stream,
    drawn from the worker's torch seed (the loader's base seed + worker id), so workers
    do not repeat each other's augmentations and a seeded run is reproducible."""
    info = torch.utils.data.get_worker_info()
    transform = getattr(info.dataset, "transform", None) if info is not None else None
    if info is not None and transform is not None:
        transform.set_random_seed(info.seed % 2**32)


class GeoDataModule(L.LightningDataModule):
    """Geo-tagged images of one dataset, split geographically, for training and retrieval.

    Args:
        root: dataset folder (or manifest.csv) readable by :func:`read_dataset`.
        format: reader name; detected from the layout when None.
        modality: ``rgb``, ``segmentation`` (colour-coded masks) or ``descriptors``.
        mask_dir: predicted masks for ``segmentation`` (ground-truth labels when None).
        image_size: network input (height, width).
        batch_size: training tuples per step (thesis: 4).
        eval_batch_size: images per step when embedding.
        num_workers: DataLoader worker processes for image loading, or ``auto``: chosen by
            the usable cores (:mod:`semloc.data.loading`; none on 2 cores, where
            workers were measured to slow extraction down).
        query_traversals: restrict queries to these traversals (all when None).
        resplit: recompute the geographic split even if the table has one.
        split_gap_m: guard gap between splits (at least the negative threshold).
        split_variant: which split variant (thesis: average over at least two).
        augment: photometric augmentation of training RGB images: a preset of
            :mod:`semloc.data.augment` (``none``, ``colour``, ``conditions``; ``true`` =
            ``colour``), checked here so a bad name fails before any training.
        train_on: ``tuples`` (place recognition: the task mines tuples from row
            indices), ``places`` (place recognition: P places x K images a batch, for
            the multi-similarity loss) or ``labelled_images`` (segmentation: image +
            label batches).
        places_per_batch, images_per_place: P and K of ``places`` (GSV-Cities: 120 x 4).
        place_radius_m: ``places``: a place holds the train images within this distance
            along the route of its centre.
        place_spacing_m: ``places``: centres this far apart along the route (more than
            twice ``place_radius_m``: neighbouring places share no image).
        generate: a SynthTown preset to generate into ``root`` when it does not exist
            (Lightning's ``prepare_data``), so a config runs on a fresh clone.
        generate_seed: seed of that generation.
        descriptor_stores: for ``descriptors``: one store folder per method, concatenated
            in this order (``semloc extract`` output, ``<traversal>.npy/.json``).
        train_queries_from: splits whose queries train (tuples); anything but
            ``["train"]`` needs ``descriptors`` (Hybrid-VL_FL trains on train + val).
    """

    hparams: AttributeDict  # for mypy: save_hyperparameters() fills an AttributeDict

    def __init__(
        self,
        root: str,
        format: str | None = None,
        modality: DataModality = "rgb",
        mask_dir: str | None = None,
        image_size: tuple[int, int] = (120, 160),
        batch_size: int = 4,
        eval_batch_size: int = 32,
        num_workers: Workers = AUTO,
        query_traversals: Sequence[str] | None = None,
        resplit: bool = False,
        split_gap_m: float = 25.0,
        split_variant: int = 0,
        augment: bool | str = False,
        generate: str | None = None,
        generate_seed: int = 0,
        train_on: TrainOn = "tuples",
        descriptor_stores: Sequence[str] | None = None,
        train_queries_from: Sequence[str] = ("train",),
        places_per_batch: int = 16,
        images_per_place: int = 4,
        place_radius_m: float = 5.0,
        place_spacing_m: float = 15.0,
    ) -> None:
        super().__init__()
        check_fields(locals(), DATA_RANGES, prefix="data.")
        if train_on not in TRAIN_ON:
            expected = ", ".join(TRAIN_ON)
            raise SemlocInputError(f"data.train_on: one of {expected}, got {train_on!r}")
        if train_on == "places" and modality == "descriptors":
            raise SemlocInputError("data.train_on=places trains on images: rgb or segmentation")
        if train_on == "labelled_images" and modality != "rgb":
            raise SemlocInputError("train_on=labelled_images segments photographs: modality rgb")
        if (modality == "descriptors") != bool(descriptor_stores):
            raise SemlocInputError("descriptor_stores go with modality descriptors, and only it")
        if list(train_queries_from) != ["train"] and modality != "descriptors":
            raise SemlocInputError("train_queries_from other than [train] needs descriptors")
        if not train_queries_from or not set(train_queries_from) <= {"train", "val"}:
            raise SemlocInputError(
                f"train_queries_from {list(train_queries_from)}: train and/or val (never test)"
            )
        photometric_steps(augment)  # validates the preset name
        self.save_hyperparameters()
        self.root = Path(root)
        self.descriptors = ConcatenatedDescriptors(descriptor_stores) if descriptor_stores else None
        self.tables: dict[str, tuple[GeoImageTable, GeoImageTable]] = {}
        self.labelled: dict[str, GeoImageTable] = {}
        self.places: list[np.ndarray] = []  # train_on=places: rows of place_table per place
        self.place_table: GeoImageTable | None = None
        self.predict_tables: list[GeoImageTable] = []

    # ---------------------------------------------------------------- set-up
    def prepare_data(self) -> None:
        """Generate the configured SynthTown preset into ``root`` if it is missing."""
        if self.hparams.generate and not (self.root / "manifest.csv").is_file():
            from semloc.data.synthtown import generate

            generate(self.hparams.generate, self.root, seed=self.hparams.generate_seed)

    def read_table(self) -> GeoImageTable:
        """The dataset's table as read, its queries restricted to ``query_traversals``."""
        table = read_dataset(self.root, format=self.hparams.format)
        if self.hparams.query_traversals:
            table = table.restrict_queries(self.hparams.query_traversals)
        return table

    def load_table(self) -> GeoImageTable:
        """The dataset's table with the configured geographic split assigned: cut when it
        has none, re-cut when ``resplit``; refused in one line for a table without lat/lon."""
        return self._split(self.read_table())

    def _split(self, table: GeoImageTable) -> GeoImageTable:
        hp = self.hparams
        if hp.resplit or table.needs_split:
            table = assign_geographic_splits(table, gap_m=hp.split_gap_m, variant=hp.split_variant)
        return table

    def setup(self, stage: str | None = None) -> None:
        """Read the table once; cut each split into (database, queries) and labelled rows,
        or, for ``predict``, the table into one table per traversal.

        A table with neither splits nor lat/lon (explicit ``positives``, e.g. VPR-Bench)
        cannot be cut geographically and needs no cut to be evaluated: unless a fit (or
        ``resplit``) asks for a cut, refused in one line, the whole table is both the val
        and the test split, scored by its positives. A fit needs train and val splits.
        """
        if stage == "predict":
            if not self.predict_tables:
                table = self.read_table()
                self.predict_tables = [table.select(traversal=t) for t in table.traversals]
            return
        places = stage in (None, "fit") and self.hparams.train_on == "places"
        if self.tables or self.labelled:  # set up before (a validate before the fit)
            if places and self.place_table is None:
                self._cut_places(self.load_table())
            return
        table = self.read_table()
        asked = stage == "fit" or self.hparams.resplit  # what needs a (new) geographic cut
        whole = not asked and table.needs_split and not table.has_positions
        if whole:
            everything = np.ones(len(table), dtype=bool)
            splits = {split: everything for split in EVALUATION_SPLITS}
        else:
            table = self._split(table)
            splits = {split: table.rows_of_split(split) for split in SPLITS}
        retrieval = self.hparams.train_on in RETRIEVAL_TRAINING
        for split, rows in splits.items():
            if not rows.any():
                continue
            sub = table.subset(rows)
            if {"database", "query"} <= set(sub.column("role")):
                self.tables[split] = sub.database_and_queries()
            elif retrieval:
                raise SemlocInputError(
                    f"{table.source}: split {split!r} needs both database and query images"
                )
            labelled = sub.column("label_path") != ""
            if not retrieval and labelled.any():
                self.labelled[split] = sub.subset(labelled)
        if whole or stage not in (None, "fit"):
            return
        if retrieval and ("train" not in self.tables or "val" not in self.tables):
            raise SemlocInputError(f"{table.source}: needs non-empty train and val splits")
        if places:
            self._cut_places(table)
        if not retrieval and ("train" not in self.labelled or not self.loader_roles("val")):
            raise SemlocInputError(
                f"{table.source}: train_on=labelled_images needs train images with a "
                "label_path and a val split"
            )

    def _cut_places(self, table: GeoImageTable) -> None:
        """The place classes of the train rows of the split ``table``
        (:func:`~semloc.data.places.cut_places`), positions along the route taken on the
        whole table (the train section may wrap around the route's start)."""
        hp = self.hparams
        train_rows = table.rows_of_split("train")
        positions = route_positions(table)[train_rows]
        self.place_table = table.subset(train_rows)
        self.places = cut_places(
            positions,
            self.place_table.latlon(),
            hp.place_radius_m,
            hp.place_spacing_m,
            hp.images_per_place,
        )

    def split(self, name: str) -> tuple[GeoImageTable, GeoImageTable]:
        """(database, queries) tables of split ``name``."""
        if name not in self.tables:
            raise SemlocInputError(
                f"{self.root}: no {name!r} split with database and query images "
                f"(have {sorted(self.tables)})"
            )
        return self.tables[name]

    def training_queries(self) -> list[tuple[str, GeoImageTable, GeoImageTable]]:
        """``(split, database, queries)`` of each split in ``train_queries_from``; the training
        loader's indices run over their queries, concatenated in this order."""
        return [(name, *self.split(name)) for name in self.hparams.train_queries_from]

    def loader_roles(self, split: str) -> list[str]:
        """Role of each val/test loader of ``split``, in loader order.

        ``database`` and ``queries`` when the split has place-recognition ground truth,
        then ``labelled`` when it has labelled images in ``labelled_images`` mode.
        """
        roles = list(RETRIEVAL_ROLES) if split in self.tables else []
        return roles + ([LABELLED] if split in self.labelled else [])

    # ------------------------------------------------------------- datasets
    def dataset(
        self, table: GeoImageTable, train: bool = False
    ) -> GeoImageDataset | DescriptorDataset:
        """Images of ``table`` in the configured modality (augmented when ``train``), or
        their concatenated descriptors for ``descriptors``."""
        hp = self.hparams
        if self.descriptors is not None:
            return DescriptorDataset(table, self.descriptors.vectors(table))
        transform = build_transform(
            tuple(hp.image_size),
            augment=train and hp.augment,
            modality=hp.modality,
            seed=augmentation_seed(),
        )
        return GeoImageDataset(table, transform, hp.modality, hp.mask_dir)

    def _ordered(self, data: Dataset, sampler: Sampler | None = None) -> DataLoader:
        return DataLoader(
            data,
            batch_size=self.hparams.eval_batch_size,
            shuffle=False,
            sampler=sampler,
            worker_init_fn=reseed_worker,
            **loader_options(self.hparams.num_workers),
        )

    def _evaluation_share(self, data: Dataset) -> Sampler | None:
        """With several processes (a DDP trainer), this rank's share of ``data``: every
        ``world_size``-th image, each image on exactly one rank. Lightning's own sampler
        would repeat a few images to give every rank as many, and a repeated image would
        count twice in an mIoU; the retrieval callback reassembles the tables by their
        ``index``. None with one process: the whole of ``data``, in order."""
        trainer = self.trainer
        if trainer is None or trainer.world_size == 1:
            return None
        return UnrepeatedDistributedSampler(
            data, num_replicas=trainer.world_size, rank=trainer.global_rank, shuffle=False
        )

    def loader(self, table: GeoImageTable) -> DataLoader:
        """An ordered, un-augmented loader of ``table`` for embedding."""
        return self._ordered(self.dataset(table))

    def labelled_dataset(self, table: GeoImageTable, train: bool = False) -> LabelledImageDataset:
        """(image, label map) pairs of ``table``, jointly augmented when ``train``."""
        hp = self.hparams
        transform = build_joint_transform(
            tuple(hp.image_size), train=train, augment=hp.augment, seed=augmentation_seed()
        )
        return LabelledImageDataset(table, transform)

    def evaluation_loaders(self, split: str) -> list[DataLoader]:
        """The ordered loaders of a split, one per role of :meth:`loader_roles`, in order
        (with several processes, each rank's share of them: :meth:`_evaluation_share`)."""
        loaders = []
        for role in self.loader_roles(split):
            data: Dataset
            if role == LABELLED:
                data = self.labelled_dataset(self.labelled[split])
            else:
                data = self.dataset(self.split(split)[RETRIEVAL_ROLES.index(role)])
            loaders.append(self._ordered(data, self._evaluation_share(data)))
        if not loaders:
            raise SemlocInputError(
                f"{self.root}: no {split!r} images to evaluate (splits with database and "
                f"query images: {sorted(self.tables)}; with labels: {sorted(self.labelled)})"
            )
        return loaders

    def train_dataloader(self) -> DataLoader:
        """``tuples``: shuffled batches of training-query row indices (the task mines their
        tuples); ``places``: P places x K images (:class:`~semloc.data.places.
        PlaceBatchSampler`), each sample with its ``place``; ``labelled_images``:
        shuffled, augmented (image, label) batches."""
        hp = self.hparams
        if hp.train_on == "labelled_images":
            data = self.labelled_dataset(self.labelled["train"], train=True)
            return DataLoader(
                data,
                batch_size=hp.batch_size,
                shuffle=True,
                worker_init_fn=reseed_worker,
                **loader_options(hp.num_workers),
                # DeepLabV3+'s image-pooling batch norm cannot train on a batch of one
                drop_last=len(data) > hp.batch_size,
            )
        if hp.train_on == "places":
            assert self.place_table is not None, "setup('fit') cuts the places"
            places = PlaceLabelled(
                self.dataset(self.place_table, train=True), self.places, len(self.place_table)
            )
            sampler = PlaceBatchSampler(
                self.places, hp.places_per_batch, hp.images_per_place, augmentation_seed()
            )
            return DataLoader(
                places,
                batch_sampler=sampler,
                worker_init_fn=reseed_worker,
                **loader_options(hp.num_workers),
            )
        n_queries = sum(len(queries) for _, _, queries in self.training_queries())
        indices = cast(Dataset, torch.arange(n_queries))  # a Tensor indexes like a Dataset
        return DataLoader(indices, batch_size=hp.batch_size, shuffle=True)

    def val_dataloader(self) -> list[DataLoader]:
        return self.evaluation_loaders("val")

    def test_dataloader(self) -> list[DataLoader]:
        return self.evaluation_loaders("test")

    def predict_dataloader(self) -> list[DataLoader]:
        """One ordered loader per traversal of the table (:attr:`predict_tables`), every
        image in table order: what ``semloc predict`` describes, one store per loader."""
        return [self.loader(table) for table in self.predict_tables]


def attached_datamodule(trainer: L.Trainer) -> GeoDataModule:
    """``trainer.datamodule``, typed: Lightning attaches it at run time (its DataConnector)
    without declaring it on ``Trainer``; every semloc task runs on a GeoDataModule."""
    return trainer.datamodule  # type: ignore[attr-defined]  # set by Lightning, undeclared
