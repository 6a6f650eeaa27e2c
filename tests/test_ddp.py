"""Fits on two processes: Lightning DDP with gloo on the CPU (``pytest -k ddp``).

The DDP fits run ``semloc fit`` in a subprocess, as a user would: Lightning's DDP
launcher starts the second rank by running the same command line again (the one-process
fits and validations they are compared with run in this process). What is checked:

- :mod:`semloc.training.distributed` on a real two-process gloo group: the gathered
  validation tables hold each row once, in table order, whatever the shards;
- NetVLAD (SynthTown ``tiny``): the ranks mine disjoint shards of the training queries
  that together cover them all, count them together (so the mining cache refreshes and
  checkpoints agree), score the whole val tables (one process validating the DDP
  checkpoint gets the very recall the DDP fit logged), reach the recall of a one-process
  fit within a tolerance, and resume from their checkpoint;
- segmentation: the val mIoU of a DDP fit is that of one process validating the same
  checkpoint (no image counted twice or left out).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
import yaml
from tiny_fits import tiny_netvlad_arguments
from torch.utils.data import DistributedSampler

from semloc.cli import main
from semloc.data.datamodule import GeoDataModule
from semloc.reporting.tensorboard import logged_scalars
from semloc.training import distributed
from semloc.training.mining import HardNegativeMiner

pytestmark = pytest.mark.slow  # every test here starts processes that train

REPO = Path(__file__).resolve().parents[1]
NETVLAD_CONFIG = REPO / "configs" / "netvlad" / "synthtown_rgb.yaml"
SEGMENTATION_CONFIG = REPO / "configs" / "segmentation" / "synthtown_source.yaml"
DDP = ["--trainer.strategy=ddp", "--trainer.devices=2", "--trainer.accelerator=cpu"]
TWO_RANKS = 2
VAL_RADIUS_M = 5.0
"""Recall within 5 m, not the configs' 25 m, at which every val query of ``tiny`` finds
its place (recall 1.0 whatever the descriptors: nothing to compare)."""
RECALL_TOLERANCE = 0.15
"""How far the val recall of the DDP fit may lie from the one-process fit's (30 val
queries: 4 of them). The two fits train differently: the shuffled batches of the
DistributedSampler are not the one-process order, each step averages the gradients of two
half-batches of tuples, and the frozen-cache and skipped-tuple choices follow the batches;
on ``tiny`` they land 2 queries apart (recall@1 0.53 vs 0.60, recall@5 0.87 vs 0.80).
This bounds how differently DDP trains; it cannot judge the gather, as on 30 queries
scoring each rank's own half of the tables moves recall by as much (recall@1 0.40 and
0.47, recall@5 1.0, for the DDP weights' 0.53 and 0.87). The gather is checked exactly
instead: one process validating the DDP fit's checkpoint must log the very recall the DDP
fit logged, a partial table logs none, and repeated rows are the gloo test's (here a
repeated database row would not change recall at all)."""


def _semloc(*args: str) -> None:
    """Run ``semloc *args``: a DDP command in a subprocess (Lightning's launcher starts the
    second rank by running the same command line again; one thread per process: 2 shared
    cores), a one-process command here (the same code, without a second interpreter's
    start-up)."""
    if not set(DDP) <= set(args):
        assert main(list(args)) == 0
        return
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1", "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [sys.executable, "-m", "semloc", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]


def _scalar(run: Path, tag: str) -> list[float]:
    """The values logged under ``tag`` in the TensorBoard run folder ``run``."""
    return [value for _, value in logged_scalars(run).get(tag, [])]


# ------------------------------------------------------- the collectives themselves


def _gather_worker(rank: int, init_file: str, out: str) -> None:
    """One rank of a gloo group: gather shards of a 7-row table as the samplers make them."""
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=2)
    try:
        n = 7
        table = torch.arange(n * 3, dtype=torch.float32).view(n, 3)
        results = {}
        for name, sampler in {
            "padded": DistributedSampler(range(n), 2, rank, shuffle=False),  # rank 1 repeats 0
            "shuffled": DistributedSampler(range(n), 2, rank, shuffle=True, seed=3),
        }.items():
            rows = torch.tensor(list(sampler))
            results[name] = distributed.gather_table(table[rows], rows, n)
            results[f"{name}_partial"] = distributed.gather_table(table[rows[1:]], rows[1:], n)
        mine = distributed.rank_rows(n)
        results["blocks"] = distributed.gather_rows(table[torch.from_numpy(mine)])
        results["sum"] = distributed.sum_over_ranks(rank + 1)
        results["objects"] = distributed.gather_objects({"rank": rank})
        torch.save(results, Path(out) / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


@pytest.mark.skipif(not dist.is_gloo_available(), reason="torch built without gloo")
def test_ddp_gathered_tables_hold_every_row_once_in_table_order(tmp_path):
    mp.spawn(_gather_worker, args=(str(tmp_path / "init"), str(tmp_path)), nprocs=TWO_RANKS)
    table = torch.arange(21, dtype=torch.float32).view(7, 3)
    for rank in range(TWO_RANKS):
        got = torch.load(tmp_path / f"rank{rank}.pt", weights_only=False)
        assert torch.equal(got["padded"], table) and torch.equal(got["shuffled"], table)
        assert got["padded_partial"] is None and got["shuffled_partial"] is None
        assert torch.equal(got["blocks"], table)  # rank 0's rows 0-2, then rank 1's 3-6
        assert got["sum"] == 3 and got["objects"] == [{"rank": 0}, {"rank": 1}]


def test_ddp_helpers_are_the_identity_on_one_process():
    table = torch.rand(5, 2)
    rows = torch.arange(5)
    assert distributed.world_size() == 1 and distributed.rank() == 0
    assert torch.equal(distributed.gather_table(table, rows, 5), table)
    assert distributed.gather_table(table[:4], rows[:4], 5) is None
    assert distributed.rank_rows(5).tolist() == [0, 1, 2, 3, 4]
    assert distributed.sum_over_ranks(4) == 4 and distributed.gather_objects("x") == ["x"]


# ---------------------------------------------------------------- NetVLAD fits


def _netvlad_config(tmp_path: Path) -> Path:
    """The LD-VL config with recall scored within :data:`VAL_RADIUS_M`."""
    callbacks = [
        {
            "class_path": "semloc.callbacks.RetrievalValidation",
            "init_args": {"radius_m": VAL_RADIUS_M},
        },
        {
            "class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
            "init_args": {"monitor": "val/recall@5", "mode": "max", "filename": "best-{epoch:02d}"},
        },
        {
            "class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
            "init_args": {"filename": "last", "enable_version_counter": False},
        },
    ]
    config = tmp_path / "netvlad.yaml"
    config.write_text(
        yaml.safe_dump({"base": str(NETVLAD_CONFIG), "trainer": {"callbacks": callbacks}})
    )
    return config


def _netvlad(command: str, config: Path, data: Path, runs: Path, *extra: str) -> Path:
    """``semloc <command>`` of the tiny LD-VL fit (tests/tiny_fits.py); the TensorBoard
    run folder."""
    _semloc(command, "--config", str(config), *tiny_netvlad_arguments(data, runs), *extra)
    return runs / "synthtown_rgb" / "version_0"


@pytest.fixture(scope="module")
def netvlad_fits(synthtown_tiny, tmp_path_factory) -> dict[str, Path]:
    """Two epochs on one process and on two (the run folders), and the config."""
    tmp = tmp_path_factory.mktemp("ddp-netvlad")
    config = _netvlad_config(tmp)
    fit = ["--trainer.max_epochs=2"]
    return {
        "config": config,
        "single": _netvlad("fit", config, synthtown_tiny, tmp / "single", *fit),
        "ddp": _netvlad("fit", config, synthtown_tiny, tmp / "ddp", *fit, *DDP),
    }


def _training_split(data: Path) -> tuple[int, set[int]]:
    """The fits' training database size and the training queries that can form a tuple."""
    dm = GeoDataModule(str(data), resplit=True, split_gap_m=10, image_size=(72, 96))
    dm.setup("fit")
    database, queries = dm.split("train")
    miner = HardNegativeMiner(database.latlon(), queries.latlon(), tns_m=10, positive_radius_m=5)
    return len(database), set(miner.usable_queries.tolist())


def test_ddp_ranks_mine_disjoint_shards_that_cover_every_query(netvlad_fits, synthtown_tiny):
    n_database, usable = _training_split(synthtown_tiny)
    # train/tuples: the epoch's tuples summed over both ranks. Each rank mines its shard:
    # the two shards hold every query once, plus one repeated to even them out (31 queries)
    tuples = _scalar(netvlad_fits["ddp"], "train/tuples")
    assert len(tuples) == 2 and all(len(usable) <= t <= len(usable) + 1 for t in tuples)
    assert _scalar(netvlad_fits["single"], "train/tuples") == [len(usable)] * 2
    miner = torch.load(netvlad_fits["ddp"] / "checkpoints" / "last.ckpt", weights_only=False)[
        "semloc_miner"
    ]
    # the ranks swapped what they mined: rank 0's checkpoint has every query's negatives
    assert set(miner["previous_negatives"]) == usable
    # the count since the last refresh is both ranks' (one rank's would be about half): an
    # epoch's when the cache is refreshed at each epoch's start (refresh_each_epoch), else two
    assert len(usable) <= miner["queries_since_refresh"] <= 2 * (len(usable) + 1)
    assert len(miner["database_descriptors"]) == n_database  # both ranks' blocks, gathered


def test_ddp_recall_is_of_the_whole_val_tables_and_near_one_process(
    netvlad_fits, synthtown_tiny, tmp_path
):
    ddp, single = netvlad_fits["ddp"], netvlad_fits["single"]
    # one process validating the DDP fit's last weights scores what the DDP fit logged
    last = ddp / "checkpoints" / "last.ckpt"
    validated = _netvlad(
        "validate", netvlad_fits["config"], synthtown_tiny, tmp_path, f"--ckpt_path={last}"
    )
    for n in (1, 5, 10):
        tag = f"val/recall@{n}"
        assert _scalar(validated, tag) == _scalar(ddp, tag)[-1:], tag
        assert abs(_scalar(ddp, tag)[-1] - _scalar(single, tag)[-1]) <= RECALL_TOLERANCE, tag
    assert len(list((ddp / "checkpoints").glob("best-*.ckpt"))) == 1  # monitored on each rank


def test_ddp_fit_resumes_from_its_checkpoint(netvlad_fits, synthtown_tiny, tmp_path):
    saved = tmp_path / "saved.ckpt"
    shutil.copy(netvlad_fits["ddp"] / "checkpoints" / "last.ckpt", saved)
    before = torch.load(saved, weights_only=False)["semloc_miner"]
    run = _netvlad(
        "fit",
        netvlad_fits["config"],
        synthtown_tiny,
        tmp_path / "resumed",
        "--trainer.max_epochs=3",
        f"--ckpt_path={saved}",
        *DDP,
    )
    resumed = torch.load(run / "checkpoints" / "last.ckpt", weights_only=False)
    assert resumed["epoch"] == 2 and len(_scalar(run, "val/recall@5")) == 1
    after = resumed["semloc_miner"]
    # the restored cache was used (a fresh miner would have refreshed once, in its first
    # step), refreshed at most at the epoch's start; the count goes on from the saved one
    # when it was not
    assert after["n_refreshes"] in (before["n_refreshes"], before["n_refreshes"] + 1)
    counted = after["queries_since_refresh"]
    if after["n_refreshes"] == before["n_refreshes"]:
        counted -= before["queries_since_refresh"]
    _, usable = _training_split(synthtown_tiny)
    assert len(usable) <= counted <= len(usable) + 1
    assert set(after["previous_negatives"]) == usable


# ----------------------------------------------------------------- segmentation


def _segmentation(command: str, data: Path, runs: Path, *extra: str) -> Path:
    """``semloc <command>`` of a tiny segmentation fit (with downstream recall); the run."""
    _semloc(
        command,
        "--config",
        str(SEGMENTATION_CONFIG),
        f"--data.root={data}",
        "--data.format=synthtown",
        "--data.train_on=labelled_images",
        "--data.image_size=[64,80]",
        "--data.batch_size=2",
        "--data.eval_batch_size=4",
        "--model.init_args.encoder_weights=null",
        "--trainer.max_epochs=1",
        "--trainer.limit_train_batches=2",
        f"--trainer.default_root_dir={runs}",
        f"--trainer.logger.init_args.save_dir={runs}",
        "--trainer.logger.init_args.version=0",
        "--trainer.enable_progress_bar=false",
        "--trainer.enable_model_summary=false",
        "--trainer.callbacks+=semloc.callbacks.RetrievalValidation",
        *extra,
    )
    return runs / "synthtown_source" / "version_0"


def test_ddp_segmentation_scores_every_val_image_once(synthtown_tiny, tmp_path):
    """23 labelled val images on two ranks: Lightning's sampler would score the first one
    twice (2.0e-3 off in relative mIoU here) and a rank's own half is 1-11% off; float
    rounding in the other batches could move a pixel's class at most (about 1e-4)."""
    ddp = _segmentation("fit", synthtown_tiny, tmp_path / "ddp", *DDP)
    last = ddp / "checkpoints" / "last.ckpt"
    one = _segmentation("validate", synthtown_tiny, tmp_path / "one", f"--ckpt_path={last}")
    miou = _scalar(ddp, "val/miou")
    assert len(miou) == 1 and 0.0 <= miou[0] <= 1.0
    assert _scalar(one, "val/miou") == pytest.approx(miou, rel=5e-4)
    assert _scalar(one, "val/pixel_acc") == pytest.approx(_scalar(ddp, "val/pixel_acc"), rel=5e-4)
    assert _scalar(one, "val/recall@5") == _scalar(ddp, "val/recall@5")
