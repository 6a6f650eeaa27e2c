"""NetVLAD training through `semloc fit`: TensorBoard metrics, recall@5 checkpoints, resume."""

import json
from pathlib import Path

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tiny_fits import tiny_netvlad_arguments

from semloc.cli import main
from semloc.data.descriptor_store import DescriptorStore
from semloc.tasks.place_recognition import PlaceRecognitionModule

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "netvlad" / "synthtown_rgb.yaml"


@pytest.fixture(scope="module")
def tiny(synthtown_tiny) -> Path:
    return synthtown_tiny


def _fit(data: Path, runs: Path, epochs: int, *extra: str, command: str = "fit") -> int:
    arguments = [command, "--config", str(CONFIG), *tiny_netvlad_arguments(data, runs)]
    return main([*arguments, f"--trainer.max_epochs={epochs}", *extra])


def _scalars(run_dir: Path) -> dict[str, list[float]]:
    acc = EventAccumulator(str(run_dir)).Reload()
    return {tag: [e.value for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


@pytest.mark.slow
def test_fit_logs_recall_checkpoints_by_it_and_resumes(tiny, tmp_path):
    runs = tmp_path / "runs"
    every_1000_queries = "--model.init_args.refresh_each_epoch=false"  # counted across epochs
    assert _fit(tiny, runs, 2, every_1000_queries) == 0
    run_dir = runs / "synthtown_rgb" / "version_0"
    scalars = _scalars(run_dir)
    assert len(scalars["val/recall@5"]) == 2  # one value per epoch
    assert all(0.0 <= r <= 1.0 for r in scalars["val/recall@5"])
    assert {"val/recall@1", "val/recall@10", "val/top1_recall@25m", "train/loss"} <= set(scalars)
    assert "train/cache_refresh_s" in scalars and "val/recall@5/night" in scalars
    assert (runs / "centroids.pt").is_file()

    ckpts = run_dir / "checkpoints"
    best = [p for p in ckpts.glob("best-*.ckpt")]
    assert len(best) == 1
    best_epoch = int(best[0].stem.split("=")[1])
    assert scalars["val/recall@5"][best_epoch] == max(scalars["val/recall@5"])
    state = torch.load(ckpts / "last.ckpt", weights_only=False)
    assert state["epoch"] == 1
    miner = state["semloc_miner"]
    assert miner["n_refreshes"] >= 1
    assert bool(state["state_dict"]["net.netvlad.initialised"])

    # resume: the epoch count continues and the mining state is the saved one
    assert _fit(tiny, runs, 3, every_1000_queries, f"--ckpt_path={ckpts / 'last.ckpt'}") == 0
    resumed = torch.load(ckpts / "last.ckpt", weights_only=False)
    assert resumed["epoch"] == 2
    # the restored miner keeps counting (a fresh one would restart at one epoch's queries)
    per_epoch = miner["queries_since_refresh"] // 2
    assert resumed["semloc_miner"]["queries_since_refresh"] == 3 * per_epoch
    assert resumed["semloc_miner"]["n_refreshes"] == miner["n_refreshes"]  # cache was restored
    assert len(_scalars(run_dir)["val/recall@5"]) == 3

    # `semloc test` scores the test split with the best checkpoint
    assert _fit(tiny, runs, 3, f"--ckpt_path={best[0]}", command="test") == 0
    test_scalars = _scalars(run_dir)
    assert 0.0 <= test_scalars["test/recall@5"][-1] <= 1.0
    assert "test/top1_recall@25m" in test_scalars

    # `semloc extract` writes one descriptor store per traversal of the test queries
    stores = tmp_path / "stores"
    code = main(
        ["extract", "--ckpt", str(best[0]), "--data", str(tiny), "--out", str(stores)]
        + ["--split", "test", "--role", "query"]
    )
    assert code == 0
    night = DescriptorStore.open(stores / "night", verify=True)
    assert night.dim == 16 * 256 and len(night) == len(night.paths) > 0

    # `semloc index build|search`: the night queries against the test database
    assert (
        main(
            ["extract", "--ckpt", str(best[0]), "--data", str(tiny), "--out", str(stores)]
            + ["--split", "test", "--role", "database"]
        )
        == 0
    )
    index = tmp_path / "index"
    assert (
        main(["index", "build", "--store", str(stores / "overcast-reference"), "--out", str(index)])
        == 0
    )
    hits = tmp_path / "hits.json"
    assert (
        main(
            [
                "index",
                "search",
                "--index",
                str(index),
                "--queries",
                str(stores / "night"),
                "--k",
                "3",
                "--out",
                str(hits),
            ]
        )
        == 0
    )
    matrices = json.loads(hits.read_text())
    assert len(matrices["indices_k_by_m"]) == 3
    assert len(matrices["indices_k_by_m"][0]) == len(night) == len(matrices["queries"])

    # `semloc pca` adds a whitened projection fitted on training descriptors
    reduced = tmp_path / "pca.ckpt"
    assert main(["pca", "--ckpt", str(best[0]), "--dim", "8", "--out", str(reduced)]) == 0
    module = PlaceRecognitionModule.load_from_checkpoint(reduced, map_location="cpu")
    assert module.net.descriptor_dim == 8
    images = torch.rand(3, 3, 72, 96)
    with torch.no_grad():
        out = module.net(images)
    assert out.shape == (3, 8)
    torch.testing.assert_close(out.norm(dim=1), torch.ones(3))


@pytest.mark.slow
def test_the_fast_training_path_fits_and_skips_only_easy_tuples(tiny, tmp_path):
    """The default path (distinct images, frozen-prefix cache, easy tuples skipped) trains
    as the plain one does: every mined tuple is counted, the easy ones are left out, and
    recall is logged."""
    runs = tmp_path / "runs"
    assert _fit(tiny, runs, 2, "--model.init_args.frozen_cache_mb=64") == 0
    scalars = _scalars(runs / "synthtown_rgb" / "version_0")
    tuples, skipped = sum(scalars["train/tuples"]), sum(scalars["train/skipped_tuples"])
    assert tuples > 0 and 0 <= skipped <= tuples
    assert len(scalars["val/recall@5"]) == 2 and all(0 <= r <= 1 for r in scalars["val/recall@5"])


@pytest.mark.slow
def test_a_fit_trains_the_same_with_or_without_its_centroid_cache(tiny, tmp_path):
    """Computing the centroids iterates a loader, which draws from the global RNG; it is
    isolated, so the shuffling (and the weights) do not depend on the cache being there."""
    cache = tmp_path / "centroids.pt"
    weights = []
    for run in ("fresh", "cached"):  # the first run writes the cache, the second reads it
        runs = tmp_path / run
        extra = f"--model.init_args.centroids_cache={cache}"
        assert _fit(tiny, runs, 1, extra, "--trainer.enable_checkpointing=true") == 0
        state = torch.load(next(runs.rglob("last.ckpt")), weights_only=False)["state_dict"]
        weights.append(state)
    assert cache.is_file()
    for key, value in weights[0].items():
        assert torch.equal(value, weights[1][key]), key


@pytest.mark.slow
@pytest.mark.parametrize(("each_epoch", "refreshed_epochs"), [(True, 3), (False, 1)])
def test_the_mining_cache_is_refreshed_every_epoch_by_default(
    tiny, tmp_path, each_epoch, refreshed_epochs
):
    """tiny mines far fewer than 10,000 queries in 3 epochs: only the per-epoch refresh
    recomputes the cache after the first step (``train/cache_refresh_s`` is logged in
    the epochs that refreshed)."""
    runs = tmp_path / "runs"
    settings = ["--model.init_args.cache_refresh=10000"]
    settings += [f"--model.init_args.refresh_each_epoch={str(each_epoch).lower()}"]
    assert _fit(tiny, runs, 3, *settings) == 0
    scalars = _scalars(runs / "synthtown_rgb" / "version_0")
    assert len(scalars["train/cache_refresh_s"]) == refreshed_epochs


def test_channels_last_gives_the_descriptors_of_the_contiguous_network():
    torch.manual_seed(0)
    settings = {"backbone": "alexnet", "pretrained": None, "num_clusters": 8}
    fast = PlaceRecognitionModule(**settings, channels_last=True, allow_uninitialised=True)
    plain = PlaceRecognitionModule(**settings, channels_last=False, allow_uninitialised=True)
    plain.load_state_dict(fast.state_dict())
    conv = next(m for m in fast.net.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    batch = {"image": torch.rand(2, 3, 72, 96)}
    with torch.no_grad():
        torch.testing.assert_close(fast.eval().embed(batch), plain.eval().embed(batch))
