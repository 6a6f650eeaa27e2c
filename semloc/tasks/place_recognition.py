"""PlaceRecognitionModule: NetVLAD trained with the triplet ranking loss (thesis Section 3.4).

One class for LD-VL (RGB input) and SD-VL (colour-coded segmentation input): the
datamodule's ``modality`` decides what the network sees. Training follows the
thesis: each step takes ``batch_size`` training queries, pairs each with its
nearest-GPS positive (Eq. 3.2) and its 10 hardest negatives beyond the TNS (Eq. 3.5)
drawn from a descriptor cache of the training split that is recomputed every
``cache_refresh`` queries (and, by default, at the start of every epoch), and
minimises Eq. 3.4. Mining runs here, in the main
process, with no gradients and in eval mode; its state is saved in checkpoints. With
several processes (``--trainer.strategy ddp``) each rank mines the queries of its share
of the batches against one cache that the ranks compute together (docs/training.md).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from semloc.data.datamodule import GeoDataModule, attached_datamodule
from semloc.data.table import GeoImageTable
from semloc.errors import Check, SemlocInputError, check_fields, integer, one_of, optional
from semloc.io import write_with_atomic
from semloc.models import (
    build_place_recognition_net,
    fit_pca,
    kmeans_centroids,
    sample_local_features,
)
from semloc.models.netvlad import MAX_CLUSTERS
from semloc.tasks.retrieval_task import OPTIMISER_RANGES, TRIPLET_RANGES, RetrievalTask
from semloc.training.distributed import gather_objects, gather_rows, rank_rows, sum_over_ranks
from semloc.training.losses import triplet_ranking_loss
from semloc.training.mining import (
    CACHE_DTYPES,
    HardNegativeMiner,
    MinedTuple,
    PositiveMode,
    compute_descriptors,
)
from semloc.training.tuple_inputs import Row, TupleInputs

MINER_KEY = "semloc_miner"
PLACE_RECOGNITION_RANGES: dict[str, Check] = {
    **OPTIMISER_RANGES,
    **TRIPLET_RANGES,
    "num_clusters": integer(1, MAX_CLUSTERS),
    "cache_refresh": integer(1),
    "candidate_pool": optional(integer(1)),
    "cache_dtype": one_of(*CACHE_DTYPES),
    "frozen_cache_mb": integer(0),
    "centroid_images": integer(1),
    "centroid_features_per_image": integer(1),
    "pca_dim": optional(integer(1)),
}
"""Checked when the module is built, so that a bad value is one line naming the field
(``-1`` clusters would be a tensor error, ``1e9`` a 384 GB allocation)."""


class PlaceRecognitionModule(RetrievalTask):
    """Backbone + NetVLAD (+ optional PCA later) trained for localization.

    Args:
        backbone: ``alexnet`` (conv5, 16K-d with K=64), ``vgg16`` (conv5_3, 32K-d),
            ``resnet18``, ``mobilenet_v2``, ``efficientnet_lite0``.
        pretrained: ``imagenet`` (local weight files only), a state-dict path, or None.
        trainable_from: freeze the layers before this one (thesis: conv2 / conv5_1).
        num_clusters: NetVLAD K (64).
        margin: m of Eq. 3.4 (0.1).
        lr, momentum, weight_decay: SGD (thesis: 1e-4, 0.9, 1e-3).
        tns_m: negatives are farther than this (25 m RobotCar, 70 m Malaga).
        positive_mode: ``gps_nearest`` (Eq. 3.2) or ``descriptor_nearest`` (NetVLAD).
        positive_radius_m: a positive lies within this radius of the query.
        n_negatives: hard negatives per tuple (10).
        cache_refresh: recompute the descriptor cache every this many queries (the
            thesis's 500-1000).
        refresh_each_epoch: recompute it at the start of every epoch too, so that the
            negatives never lag the network by more than an epoch on a training set
            smaller than ``cache_refresh`` queries (SynthTown ``small``: 315 an epoch,
            which kept the same negatives for 3 epochs). Off: the thesis's schedule.
        candidate_pool: mine among this many random negatives (+ previous) per query.
        cache_dtype: ``float32`` or ``float16`` storage of the mining cache (half the
            memory; see :mod:`semloc.training.mining`).
        distinct_images: run each distinct image of a step once (the loss is unchanged;
            trainable batch norms see each image once; :mod:`semloc.training.tuple_inputs`).
            Off: every image of every tuple is run, as the thesis's loop does.
        frozen_cache_mb: keep the frozen layers' output per training image, up to this
            many MB (0: off; ignored when the training images are augmented). Exact: the
            same descriptors and gradients; 2.0x the tuples/s of the plain step
            (``benchmarks/results/training.json``).
        skip_easy_tuples: leave out of the step the tuples whose loss is zero on the
            mining cache (no forward, no backward); the loss stays the mean over all
            mined tuples. The cache may be stale since its last refresh: a tuple that
            became hard since then is skipped until the next one.
        channels_last: keep the network and its inputs in channels-last memory format
            (oneDNN's native layout: the same numbers up to float rounding, faster
            steps on the CPU). bf16 is not used for training: the depthwise convolutions
            of MobileNetV2's trainable stages ran 13x slower in bf16 even on a CPU with
            AMX (docs/training.md).
        centroids_cache: file where k-means centroids are cached between runs.
        centroid_images, centroid_features_per_image: k-means sample (500 × 100).
        allow_uninitialised: train from random centroids (normally refused).
        seed: seeds feature sampling, k-means and the miner.
        pca_dim: project descriptors to this dimension with PCA fitted on training
            descriptors (the thesis reduces 32K to 16K); set by ``semloc pca``.
        pca_whiten: whiten the PCA projection.
    """

    def __init__(
        self,
        backbone: str = "alexnet",
        pretrained: str | None = "imagenet",
        trainable_from: str | None = None,
        num_clusters: int = 64,
        margin: float = 0.1,
        lr: float = 1e-4,
        momentum: float = 0.9,
        weight_decay: float = 1e-3,
        tns_m: float = 25.0,
        positive_mode: PositiveMode = "gps_nearest",
        positive_radius_m: float = 10.0,
        n_negatives: int = 10,
        cache_refresh: int = 1000,
        refresh_each_epoch: bool = True,
        candidate_pool: int | None = None,
        cache_dtype: Literal["float32", "float16"] = "float32",
        distinct_images: bool = True,
        frozen_cache_mb: int = 2048,
        skip_easy_tuples: bool = True,
        channels_last: bool = True,
        centroids_cache: str | None = None,
        centroid_images: int = 500,
        centroid_features_per_image: int = 100,
        allow_uninitialised: bool = False,
        seed: int = 0,
        pca_dim: int | None = None,
        pca_whiten: bool = True,
    ) -> None:
        super().__init__()
        check_fields(locals(), PLACE_RECOGNITION_RANGES, prefix="model.init_args.")
        self.save_hyperparameters()
        self.net = build_place_recognition_net(
            backbone, pretrained, trainable_from, num_clusters, pca_dim, pca_whiten
        )
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        self.net.to(memory_format=self.memory_format)
        self.miner: HardNegativeMiner | None = None
        self._pending_miner_state: dict | None = None

    # ---------------------------------------------------------------- set-up
    def setup(self, stage: str) -> None:
        if stage != "fit":
            return
        hp = self.hparams
        database, queries = attached_datamodule(self.trainer).split("train")
        self.miner = HardNegativeMiner(
            database.latlon(),
            queries.latlon(),
            tns_m=hp.tns_m,
            positive_mode=hp.positive_mode,
            positive_radius_m=hp.positive_radius_m,
            n_negatives=hp.n_negatives,
            candidate_pool=hp.candidate_pool,
            seed=hp.seed,
            cache_dtype=hp.cache_dtype,
        )
        if not len(self.miner.usable_queries):
            raise SemlocInputError(
                f"{queries.source}: no training query has a database image within "
                f"{hp.positive_radius_m:g} m and one beyond {hp.tns_m:g} m"
            )
        if self._pending_miner_state is not None:
            self.miner.load_state_dict(self._pending_miner_state)
            self._pending_miner_state = None
        dm = attached_datamodule(self.trainer)
        datasets = {"query": dm.dataset(queries, train=True)}
        datasets["database"] = dm.dataset(database, train=True)
        augmenting = dm.hparams.augment not in (False, "none")  # a fixed image is needed
        cache_mb = 0 if augmenting else self.hparams.frozen_cache_mb
        self._tuple_inputs = TupleInputs(
            datasets, cache_mb, self.hparams.distinct_images, self.memory_format
        )

    def on_fit_start(self) -> None:
        """Cluster centroids (after any checkpoint restore), then refuse random ones."""
        assert self.miner is not None, "setup('fit') creates the miner"
        if not bool(self.net.netvlad.initialised) and not self.hparams.allow_uninitialised:
            if self.trainer.is_global_zero:
                self.initialise_centroids(attached_datamodule(self.trainer))
            self._netvlad_from_rank_zero()
        self.net.check_initialised(self.hparams.allow_uninitialised)
        self.print(
            f"training queries: {len(self.miner.usable_queries)} usable, "
            f"{self.miner.n_dropped} dropped (no positive within "
            f"{self.hparams.positive_radius_m:g} m)"
        )
        for logger in self.loggers:
            logger.log_metrics({"train/dropped_queries": float(self.miner.n_dropped)}, step=0)

    def _netvlad_from_rank_zero(self) -> None:
        """With several processes, every rank takes rank 0's NetVLAD layer (centroids,
        alpha), which only rank 0 clustered (and cached): all ranks train the same weights."""
        if self.trainer.world_size > 1:
            state = {k: v.cpu() for k, v in self.net.netvlad.state_dict().items()}
            self.net.netvlad.load_state_dict(self.trainer.strategy.broadcast(state))

    def _centroid_key(self, dm: GeoDataModule) -> dict:
        hp = self.hparams
        return {
            "backbone": hp.backbone,
            "pretrained": str(hp.pretrained),
            "num_clusters": hp.num_clusters,
            "modality": dm.hparams.modality,
            "data": str(dm.root),
            "image_size": list(dm.hparams.image_size),
            "seed": hp.seed,
        }

    def initialise_centroids(self, dm: GeoDataModule) -> None:
        """k-means on local features of ``dm``'s training database images, cached on disk."""
        hp = self.hparams
        cache = Path(hp.centroids_cache) if hp.centroids_cache else None
        key = self._centroid_key(dm)
        if cache is not None and cache.is_file():
            saved = torch.load(cache, weights_only=True)
            if saved.get("key") == key:
                self.net.netvlad.initialise(saved["centroids"], alpha=float(saved["alpha"]))
                self.print(f"NetVLAD centroids loaded from {cache}")
                return
        database, _ = dm.split("train")
        # the loader draws a base seed from the global torch RNG: isolated, so that the
        # training that follows (its shuffling) is the same with the cache or without it
        with torch.random.fork_rng(devices=[]):
            features = sample_local_features(
                self.net.backbone,
                dm.loader(database),
                per_image=hp.centroid_features_per_image,
                max_images=hp.centroid_images,
                seed=hp.seed,
            )
        centroids = kmeans_centroids(features, hp.num_clusters, seed=hp.seed)
        self.net.netvlad.initialise(centroids, features)
        if cache is not None:
            state = {"key": key, "centroids": centroids, "alpha": float(self.net.netvlad.alpha)}
            write_with_atomic(cache, lambda p: torch.save(state, p))

    def fit_projection(self, descriptors: torch.Tensor) -> None:
        """Fit the PCA(+whitening) projection on (N, D) NetVLAD descriptors of training images."""
        if self.net.projection is None:
            raise SemlocInputError("fit_projection: the model has no projection (pca_dim unset)")
        fitted = fit_pca(descriptors, self.hparams.pca_dim, whiten=self.hparams.pca_whiten)
        self.net.projection.load_state_dict(fitted.state_dict())

    # -------------------------------------------------------------- training
    def embed(self, batch: dict) -> torch.Tensor:
        return self.net(batch["image"].contiguous(memory_format=self.memory_format))

    def on_train_epoch_start(self) -> None:
        """The per-epoch refresh (``refresh_each_epoch``): taken when queries were mined
        since the last one, so that a fresh cache (the first epoch's, a resumed one's) is
        not computed twice."""
        assert self.miner is not None, "setup('fit') creates the miner"
        stale = self.miner.has_cache and self.miner.queries_since_refresh > 0
        if self.hparams.refresh_each_epoch and stale:
            self.refresh_cache()

    def refresh_cache(self) -> None:
        """Recompute the descriptors of the training database and queries (no_grad, eval).

        With several processes every rank takes this refresh at the same step (their
        query counts are summed, :meth:`_count_other_ranks`), describes its share of
        each table, and the shares are gathered: each image is described once, and every
        rank holds the same cache. The ranks also swap the negatives mined since the last
        swap (:meth:`_share_negatives`)."""
        assert self.miner is not None, "setup('fit') creates the miner"
        dm = attached_datamodule(self.trainer)
        database, queries = dm.split("train")
        start = time.perf_counter()
        db = self._describe(dm, database)
        q = self._describe(dm, queries)
        self.miner.refresh(db, q)
        self._share_negatives()
        # seconds spent refreshing in each epoch (summed), as the thesis's cost of caching
        self.log(
            "train/cache_refresh_s",
            time.perf_counter() - start,
            on_step=False,
            on_epoch=True,
            reduce_fx="sum",
        )

    def _describe(self, dm: GeoDataModule, table: GeoImageTable) -> torch.Tensor:
        """(N, D) descriptors of every row of ``table``, in row order; with several
        processes this rank computes its block of rows and gathers the others'."""
        if self.trainer.world_size == 1:
            return compute_descriptors(self.net, dm.loader(table))
        share = np.zeros(len(table), dtype=bool)
        share[rank_rows(len(table))] = True
        mine = compute_descriptors(self.net, dm.loader(table.subset(share)))
        return gather_rows(mine, self.device)

    def _share_negatives(self) -> None:
        """With several processes, every rank adopts the hard negatives that the others
        mined since the last swap, in rank order (so all hold the same): a query that
        another rank mines next (the sampler reshuffles the shards each epoch) still ranks
        its previous negatives (``candidate_pool``), and rank 0's checkpoint holds all."""
        assert self.miner is not None, "setup('fit') creates the miner"
        if self.trainer.world_size > 1:
            for negatives in gather_objects(self.miner.take_new_negatives()):
                self.miner.adopt_negatives(negatives)

    def _count_other_ranks(self, mined: int) -> None:
        """With several processes, add the queries that the other ranks mined in this step
        to the count since the refresh: every rank then holds the same count and takes the
        next refresh, whose gathers wait for every rank, at the same step."""
        assert self.miner is not None, "setup('fit') creates the miner"
        if self.trainer.world_size > 1:
            self.miner.queries_since_refresh += sum_over_ranks(mined, self.device) - mined

    def _log_epoch_sum(self, name: str, count: int) -> None:
        """Log ``count`` into the epoch's sum of ``name`` over every rank's steps. Each step
        logs it (0 too): the ranks sync what they logged, so all must log the same names."""
        self.log(name, float(count), on_step=False, on_epoch=True, reduce_fx="sum", sync_dist=True)

    def _no_step(self) -> torch.Tensor | None:
        """What a step without a tuple to learn from returns: None with one process
        (Lightning skips the step). With several Lightning refuses None, as the other
        ranks would wait in the gradient all-reduce: a zero loss on every trainable
        weight, so that this rank adds zero gradients to it."""
        if self.trainer.world_size == 1:
            return None
        weights = [p.sum() for p in self.parameters() if p.requires_grad]
        return torch.stack(weights).sum() * 0.0

    def _tuple_rows(self, tuples: list[MinedTuple]) -> tuple[list[Row], torch.Tensor]:
        """Rows of [queries; positives; negatives (B×N, padded)] and the (B, N) mask."""
        n = max(len(t.negatives) for t in tuples)
        mask = torch.zeros(len(tuples), n, dtype=torch.bool)
        negatives = []
        for i, t in enumerate(tuples):
            mask[i, : len(t.negatives)] = True
            negatives += list(t.negatives) + [t.negatives[0]] * (n - len(t.negatives))
        rows: list[Row] = [("query", t.query) for t in tuples]
        rows += [("database", t.positive) for t in tuples]
        rows += [("database", int(j)) for j in negatives]
        return rows, mask.to(self.device)

    def training_step(self, batch: torch.Tensor, batch_idx: int) -> torch.Tensor | None:
        assert self.miner is not None, "setup('fit') creates the miner"
        if self.miner.needs_refresh(cache_refresh=self.hparams.cache_refresh):
            self.refresh_cache()
        usable = set(self.miner.usable_queries.tolist())
        picked = [int(q) for q in batch if int(q) in usable]
        mined = self.miner.mine(picked)
        self._count_other_ranks(len(mined))
        self._log_epoch_sum("train/tuples", len(mined))
        tuples = mined
        if self.hparams.skip_easy_tuples:  # zero loss on the cached descriptors: no gradient
            hard = self.miner.cached_losses(mined, self.hparams.margin) > 0
            tuples = [t for t, keep in zip(mined, hard, strict=True) if keep]
            self._log_epoch_sum("train/skipped_tuples", len(mined) - len(tuples))
        if not tuples:
            return self._no_step()
        rows, mask = self._tuple_rows(tuples)
        desc = self._tuple_inputs.descriptors(self.net, rows)
        b = len(tuples)
        loss = triplet_ranking_loss(
            desc[:b],
            desc[b : 2 * b],
            desc[2 * b :].view(b, mask.shape[1], -1),
            self.hparams.margin,
            mask,
            reduction="sum",
        ) / len(mined)  # the mean over every mined tuple, skipped ones contributing 0
        self.log("train/loss", loss, prog_bar=True, batch_size=len(mined))
        return loss

    def configure_optimizers(self) -> torch.optim.Optimizer:
        hp = self.hparams
        params = [p for p in self.parameters() if p.requires_grad]
        return torch.optim.SGD(params, lr=hp.lr, momentum=hp.momentum, weight_decay=hp.weight_decay)

    # ---------------------------------------------------------- checkpoints
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        """Save the miner; with several processes (every rank runs this hook) after the
        ranks swapped their new negatives, as only rank 0's copy is written."""
        if self.miner is not None:
            self._share_negatives()
            checkpoint[MINER_KEY] = self.miner.state_dict()

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        state = checkpoint.get(MINER_KEY)
        if state is None:
            return
        if self.miner is not None:
            self.miner.load_state_dict(state)
        else:
            self._pending_miner_state = state
