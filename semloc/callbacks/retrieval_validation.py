"""RetrievalValidation: localization recall of any task that can ``embed(batch)``.

The datamodule names the role of each validation (and test) loader
(``GeoDataModule.loader_roles``); for the ``database`` and ``queries`` loaders the
task's ``validation_step`` returns ``embed(batch)`` (an (N, D) tensor), and other
loaders (``labelled`` images of a segmentation fit) are none of this callback's
business. At epoch end it searches the queries against the database (exact L2 with a
faiss flat index, as the pipeline and ``semloc evaluate`` do: 3.4x the numpy search of
``semloc.retrieval.search`` in ``benchmarks/results/retrieval.json``, same rankings up to
float32 rounding of near-ties; exact ties rank by lower row in both), and logs
``val/recall@1``, ``val/recall@5``, ``val/recall@10``, ``val/top1_recall@25m`` (thesis
Section 4.1) and, when the split has several query conditions, ``val/recall@5/<cond>``.
``ModelCheckpoint(monitor="val/recall@5", mode="max")`` then keeps the best epoch, as
the thesis picks its best model by Recall@5. It also logs a grid of queries with their
top matches to TensorBoard. A split without place-recognition ground truth (no
database/queries loaders, e.g. CamVid) is skipped silently.

With several processes (DDP) each rank embeds its share of the images; the descriptors
of all ranks are gathered into the whole tables, in table order by each image's
``index``, each image once (:func:`~semloc.training.distributed.gather_table`), so every
rank scores the same tables and logs the same recall, which ``ModelCheckpoint`` monitors
on every rank.
"""

from __future__ import annotations

from collections.abc import Sequence

import lightning as L
import numpy as np
import torch
from lightning.pytorch.loggers import TensorBoardLogger

from semloc.data.datamodule import DATABASE, QUERIES, RETRIEVAL_ROLES, attached_datamodule
from semloc.reporting.tensorboard import retrieval_grid
from semloc.retrieval.index import build_index
from semloc.retrieval.metrics import evaluate, is_positive_matrix, positives_from_table
from semloc.training.distributed import gather_table


class RetrievalValidation(L.Callback):
    """Embed, search and score the validation/test split every epoch.

    Args:
        radius_m: a retrieved image is correct within this distance (25 m).
        ns: the N of the logged Recall@N.
        grid_queries: how many queries the TensorBoard image grid shows (0: none).
        grid_top: matches per query in the grid.
    """

    def __init__(
        self,
        radius_m: float = 25.0,
        ns: Sequence[int] = (1, 5, 10),
        grid_queries: int = 6,
        grid_top: int = 3,
    ) -> None:
        self.radius_m = radius_m
        self.ns = tuple(ns)
        self.grid_queries = grid_queries
        self.grid_top = grid_top
        self._outputs: dict[str, list[torch.Tensor]] = {}
        self._indices: dict[str, list[torch.Tensor]] = {}

    # ---------------------------------------------------------- collection
    def _reset(self) -> None:
        self._outputs = {role: [] for role in RETRIEVAL_ROLES}
        self._indices = {role: [] for role in RETRIEVAL_ROLES}

    def _collect(
        self, trainer: L.Trainer, outputs, batch: dict, dataloader_idx: int, split: str
    ) -> None:
        """Keep a retrieval batch's descriptors with the table rows they describe."""
        role = attached_datamodule(trainer).loader_roles(split)[dataloader_idx]
        if role in self._outputs:
            self._outputs[role].append(outputs.detach().float().cpu())
            self._indices[role].append(batch["index"].cpu())

    def _table(self, pl_module: L.LightningModule, role: str, n: int) -> np.ndarray | None:
        """The (n, D) descriptors of the ``role`` table, in table order, gathered from every
        rank; None after a partial pass (``limit_val_batches``), when some are missing."""
        descriptors, index = torch.cat(self._outputs[role]), torch.cat(self._indices[role])
        table = gather_table(descriptors, index, n, device=pl_module.device)
        return None if table is None else table.numpy()

    def on_validation_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._reset()

    def on_test_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._reset()

    def on_validation_batch_end(
        self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0
    ):
        self._collect(trainer, outputs, batch, dataloader_idx, "val")

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        self._collect(trainer, outputs, batch, dataloader_idx, "test")

    # ------------------------------------------------------------- scoring
    def on_validation_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not trainer.sanity_checking:
            self._score(trainer, pl_module, "val")

    def on_test_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._score(trainer, pl_module, "test")

    def _score(self, trainer: L.Trainer, pl_module: L.LightningModule, split: str) -> None:
        dm = attached_datamodule(trainer)
        if not set(RETRIEVAL_ROLES) <= set(dm.loader_roles(split)):
            return  # no place-recognition ground truth in this split
        database, queries = dm.split(split)
        db_desc = self._table(pl_module, DATABASE, len(database))  # both: collectives
        q_desc = self._table(pl_module, QUERIES, len(queries))
        if db_desc is None or q_desc is None:
            return  # a partial epoch (limit_val_batches): nothing comparable to log
        k = min(max(self.ns), len(database))
        found = build_index(db_desc).search(q_desc, k=k)
        result = evaluate(
            found.indices, queries, database, self.radius_m, ns=range(1, k + 1), ds=[self.radius_m]
        )
        metrics = {f"{split}/recall@{n}": result["recall@N"][n] for n in self.ns if n <= k}
        if "top1_recall@D" in result:
            top1 = result["top1_recall@D"][self.radius_m]
            metrics[f"{split}/top1_recall@{self.radius_m:g}m"] = top1
        if len(result["per_condition"]) > 1 and k >= 5:
            for cond, per in result["per_condition"].items():
                metrics[f"{split}/recall@5/{cond}"] = per["recall@N"][5]
        # every rank scored the same gathered tables: sync_dist averages equal values
        pl_module.log_dict({key: float(v) for key, v in metrics.items()}, sync_dist=True)
        if trainer.is_global_zero:  # the one rank whose logger writes
            self._log_grid(trainer, found.indices, database, queries, split)

    def _log_grid(
        self, trainer: L.Trainer, ranked: np.ndarray, database, queries, split: str
    ) -> None:
        logger = next((lg for lg in trainer.loggers if isinstance(lg, TensorBoardLogger)), None)
        if logger is None or self.grid_queries <= 0:
            return
        top = ranked[:, : self.grid_top]
        hits = is_positive_matrix(top, positives_from_table(queries, database, self.radius_m))
        picks = np.linspace(0, len(queries) - 1, min(self.grid_queries, len(queries))).astype(int)
        dm = attached_datamodule(trainer)
        grid = retrieval_grid(dm.dataset(queries).read, dm.dataset(database).read, picks, top, hits)
        logger.experiment.add_image(
            f"{split}/retrievals", grid, global_step=trainer.global_step, dataformats="HWC"
        )
