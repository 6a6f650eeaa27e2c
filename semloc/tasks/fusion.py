"""FusionModule: Hybrid-VL_FL, feature-level fusion of SD and LD (thesis Section 3.5.2).

The datamodule (``modality: descriptors``) serves, per image, the concatenation
[SD ‖ LD] of descriptors extracted earlier; :class:`~semloc.models.fusion.FusionNet`
(Fig. 3.16) maps it to one fused descriptor, trained with the triplet ranking loss
(Eq. 3.4). Unlike NetVLAD training (Section 3.4) the tuples are mined **once,
offline**, before training, on the raw concatenated descriptors: for each training
query its nearest-GPS positive (Eq. 3.2) and its 10 hardest negatives beyond the TNS
(Eq. 3.5), each query mined against the database of its own split. The training
queries are those of the datamodule's ``train_queries_from`` splits: the thesis adds
the validation queries to the training ones (Section 3.5.2); the val split is then
no independent check, so a checkpoint selected by val recall is optimistic and only
the test split measures generalisation.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import torch
from torch import Tensor

from semloc.data.datamodule import GeoDataModule, attached_datamodule
from semloc.data.descriptor_data import DescriptorDataset
from semloc.errors import Check, SemlocInputError, check_fields, integer, one_of, optional
from semloc.models.fusion import FusionNet
from semloc.models.weighted_fusion import WeightedFusionNet
from semloc.tasks.retrieval_task import OPTIMISER_RANGES, TRIPLET_RANGES, RetrievalTask
from semloc.training.losses import semi_hard_mask, triplet_ranking_loss
from semloc.training.mining import HardNegativeMiner, MinedTuple

Variant = Literal["thesis", "compact", "weighted"]
FusionNetwork = FusionNet | WeightedFusionNet
VARIANTS: dict[str, Callable[[int], FusionNetwork]] = {
    "thesis": FusionNet.thesis,
    "compact": FusionNet.compact,
    "weighted": WeightedFusionNet,
}
Negatives = Literal["hard", "semi_hard"]
NEGATIVES: tuple[Negatives, ...] = ("hard", "semi_hard")
Optimiser = Literal["sgd", "adamw"]
FUSION_RANGES: dict[str, Check] = {
    **OPTIMISER_RANGES,
    **TRIPLET_RANGES,
    "in_dim": optional(integer(1)),
    "optimizer": one_of("sgd", "adamw"),
}
"""Checked when the module is built: one line naming the field."""


class OfflineTuples:
    """Tuples mined once (Section 3.5.2) over a pool of the training splits' descriptors.

    ``pool`` holds the raw concatenated descriptors of every database and query image
    of the training splits; ``query``, ``positive`` ``(Q,)`` and ``negatives``,
    ``mask`` ``(Q, N)`` index it per training query (the training loader's indices),
    and ``usable`` ``(Q,)`` marks the queries that formed a tuple.
    """

    def __init__(self, n_queries: int, n_negatives: int) -> None:
        self._chunks: list[Tensor] = []
        self._pool: Tensor | None = None
        self.query = torch.zeros(n_queries, dtype=torch.long)
        self.positive = torch.zeros(n_queries, dtype=torch.long)
        self.negatives = torch.zeros(n_queries, n_negatives, dtype=torch.long)
        self.mask = torch.zeros(n_queries, n_negatives, dtype=torch.bool)
        self.usable = torch.zeros(n_queries, dtype=torch.bool)
        self._rows = 0

    def add(self, db: Tensor, queries: Tensor, tuples: list[MinedTuple], first: int) -> None:
        """Append a split's descriptors to the pool and record its tuples; its queries are
        training queries ``first ..``."""
        db_start, q_start = self._rows, self._rows + len(db)
        self._chunks += [db, queries]
        self._pool = None
        self._rows += len(db) + len(queries)
        for t in tuples:
            i, n = first + t.query, len(t.negatives)
            self.query[i], self.positive[i] = q_start + t.query, db_start + t.positive
            self.negatives[i, :n] = torch.as_tensor(db_start + t.negatives)
            self.mask[i, :n] = True
            self.usable[i] = True

    @property
    def pool(self) -> Tensor:
        """(M, D) descriptors of every database and query image of the training splits."""
        if self._pool is None:
            self._pool = torch.cat(self._chunks)
        return self._pool


def mine_offline(
    dm: GeoDataModule, tns_m: float, positive_radius_m: float, n_negatives: int
) -> OfflineTuples:
    """Mine nearest-GPS positives and hard negatives once, on the raw [SD ‖ LD] vectors."""
    splits = dm.training_queries()
    tuples = OfflineTuples(sum(len(q) for _, _, q in splits), n_negatives)
    first = 0
    for _, database, queries in splits:
        db_data, q_data = dm.dataset(database), dm.dataset(queries)
        assert isinstance(db_data, DescriptorDataset) and isinstance(q_data, DescriptorDataset)
        db, q = db_data.vectors, q_data.vectors
        miner = HardNegativeMiner(
            database.latlon(),
            queries.latlon(),
            tns_m=tns_m,
            positive_mode="gps_nearest",
            positive_radius_m=positive_radius_m,
            n_negatives=n_negatives,
        )
        miner.refresh(db, q)
        tuples.add(db, q, miner.mine(miner.usable_queries), first)
        first += len(queries)
    if not bool(tuples.usable.any()):
        raise SemlocInputError(
            f"{dm.root}: no training query has a database image within {positive_radius_m:g} m "
            f"and one beyond {tns_m:g} m"
        )
    return tuples


class FusionModule(RetrievalTask):
    """Hybrid-VL_FL: FusionNet trained with Eq. 3.4 on offline-mined tuples.

    Args:
        variant: ``thesis`` (Fig. 3.16), ``compact`` (same structure, CPU-sized) or
            ``weighted`` (:class:`~semloc.models.weighted_fusion.WeightedFusionNet`: a
            learnt weight per dimension of [SD ‖ LD], starting at their equal-weight
            concatenation; semloc's, beyond the thesis).
        in_dim: length of [SD ‖ LD]; inferred from the data at set-up when None.
        margin: m of Eq. 3.4 (0.1 as for NetVLAD; the Section 3.5.2 list gives 0.2).
        lr, momentum, weight_decay: SGD (Section 3.5.2 list: 0.01, 0.99, 0.9; the
            defaults suit the compact net, which collapses to a constant output at lr 0.01).
        optimizer: ``sgd`` (the thesis's) or ``adamw`` (``momentum`` unused). AdamW
            steps each weight by about ``lr`` whatever its gradient's scale, which the
            weighted variant needs: one weight per input dimension, whose gradients
            shrink with the input's length and vary with the descriptors (an SGD rate
            that trained the 512-d test input diverged on SynthTown's 40,960-d one).
        tns_m: negatives are farther than this (25 m RobotCar, 70 m Malaga).
        positive_radius_m: a positive (the nearest database image) lies within this.
        n_negatives: hard negatives per tuple (10).
        negatives: ``hard`` (the thesis: every mined negative in Eq. 3.4) or
            ``semi_hard`` (only those the network places farther than the positive,
            :func:`~semloc.training.losses.semi_hard_mask`, chosen anew at each step).
    """

    def __init__(
        self,
        variant: Variant = "compact",
        in_dim: int | None = None,
        margin: float = 0.1,
        lr: float = 0.002,
        momentum: float = 0.9,
        weight_decay: float = 1e-3,
        tns_m: float = 25.0,
        positive_radius_m: float = 10.0,
        n_negatives: int = 10,
        negatives: Negatives = "hard",
        optimizer: Optimiser = "sgd",
    ) -> None:
        super().__init__()
        check_fields(locals(), FUSION_RANGES, prefix="model.init_args.")
        if variant not in VARIANTS:
            raise SemlocInputError(f"variant {variant!r}: expected one of {', '.join(VARIANTS)}")
        if negatives not in NEGATIVES:
            raise SemlocInputError(
                f"model.init_args.negatives: one of {', '.join(NEGATIVES)}, got {negatives!r}"
            )
        self.save_hyperparameters()
        self.net: FusionNetwork | None = None if in_dim is None else VARIANTS[variant](in_dim)
        self.tuples: OfflineTuples | None = None

    # ---------------------------------------------------------------- set-up
    def setup(self, stage: str) -> None:
        """Build the net for the data's dimension (before any checkpoint restore); for fit,
        mine the tuples once and zero-centre the input on the training descriptors."""
        dm = attached_datamodule(self.trainer)
        if dm.descriptors is None:
            raise SemlocInputError("FusionModule needs the datamodule's modality: descriptors")
        if self.net is None:
            database = next(iter(dm.tables.values()))[0]
            first = dm.dataset(database.subset([0]))
            assert isinstance(first, DescriptorDataset)  # modality descriptors, checked above
            self.hparams.in_dim = int(first.vectors.shape[1])
            self.net = VARIANTS[self.hparams.variant](self.hparams.in_dim)
        if stage == "fit":
            hp = self.hparams
            self.tuples = mine_offline(dm, hp.tns_m, hp.positive_radius_m, hp.n_negatives)
            if isinstance(self.net, FusionNet):  # 'zerocenter' (Fig. 3.16); weighted: none
                self.net.set_input_mean(self.tuples.pool)

    def on_fit_start(self) -> None:
        assert self.tuples is not None, "setup('fit') mines the tuples"
        usable = int(self.tuples.usable.sum())
        self.print(f"Hybrid-VL_FL: {usable} of {len(self.tuples.usable)} training queries usable")

    # -------------------------------------------------------------- training
    def embed(self, batch: dict) -> Tensor:
        assert self.net is not None, "built in __init__ (in_dim) or setup()"
        return self.net(batch["image"])

    def training_step(self, batch: Tensor, batch_idx: int) -> Tensor | None:
        t = self.tuples
        assert t is not None and self.net is not None, "setup('fit') mines the tuples"
        picked = batch.cpu()[t.usable[batch.cpu()]]
        if not len(picked):
            return None
        b, n = len(picked), t.negatives.shape[1]
        rows = torch.cat([t.query[picked], t.positive[picked], t.negatives[picked].flatten()])
        desc = self.net(t.pool[rows].to(self.device))
        query, positive, negatives = desc[:b], desc[b : 2 * b], desc[2 * b :].view(b, n, -1)
        mask = t.mask[picked].to(self.device)
        if self.hparams.negatives == "semi_hard":
            mask = mask & semi_hard_mask(query, positive, negatives)
        loss = triplet_ranking_loss(query, positive, negatives, self.hparams.margin, mask)
        self.log("train/loss", loss, prog_bar=True, batch_size=b)
        return loss

    def configure_optimizers(self) -> torch.optim.Optimizer:
        hp = self.hparams
        if hp.optimizer == "adamw":
            return torch.optim.AdamW(self.parameters(), lr=hp.lr, weight_decay=hp.weight_decay)
        return torch.optim.SGD(
            self.parameters(), lr=hp.lr, momentum=hp.momentum, weight_decay=hp.weight_decay
        )
