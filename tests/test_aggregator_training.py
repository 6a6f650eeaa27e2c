"""GeM, MixVPR and BoQ trained on SynthTown `tiny` through PlaceRecognitionModule, the
datamodule and the retrieval-validation callback beat the same networks untrained.

One fit per aggregator, each a few dozen steps of a random-init AlexNet (72 x 96 images,
conv1 frozen):
GeM and BoQ with the triplet loss on mined tuples, MixVPR with the multi-similarity loss
on place classes, so both recipes are exercised. Val recall@1 is over 30 queries."""

from pathlib import Path

import lightning as L
import pytest
import torch

from semloc.callbacks.retrieval_validation import RetrievalValidation
from semloc.cli import main
from semloc.data.datamodule import GeoDataModule
from semloc.tasks.place_recognition import PlaceRecognitionModule

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "netvlad"
FITS = {
    # aggregator: (aggregator_args, loss, lr, steps)
    "gem": ({}, "triplet", 0.01, 40),
    "mixvpr": (
        {"grid": [5, 6], "out_channels": 32, "out_rows": 2, "mix_depth": 1},
        "multi_similarity", 0.01, 30,
    ),
    "boq": (
        {"proj_channels": 64, "num_queries": 8, "num_layers": 1, "row_dim": 2},
        "triplet", 0.05, 40,
    ),
}  # fmt: skip


def _datamodule(data, train_on: str) -> GeoDataModule:
    return GeoDataModule(
        str(data), resplit=True, split_gap_m=10, image_size=(72, 96), eval_batch_size=64,
        train_on=train_on, places_per_batch=4, images_per_place=3, place_radius_m=2.5,
        place_spacing_m=7,
    )  # fmt: skip


def _recall_before_and_after(data, aggregator: str) -> tuple[float, float]:
    arguments, loss, lr, steps = FITS[aggregator]
    L.seed_everything(0)
    dm = _datamodule(data, "tuples" if loss == "triplet" else "places")
    module = PlaceRecognitionModule(
        backbone="alexnet", pretrained=None, trainable_from="conv2", lr=lr,
        aggregator=aggregator, aggregator_args=arguments, loss=loss, tns_m=10,
        positive_radius_m=5,
    )  # fmt: skip
    trainer = L.Trainer(
        max_steps=steps, max_epochs=1000, logger=False, enable_checkpointing=False,
        enable_progress_bar=False, enable_model_summary=False, num_sanity_val_steps=0,
        check_val_every_n_epoch=1000, accelerator="cpu",
        callbacks=[RetrievalValidation(radius_m=5, grid_queries=0)],
    )  # fmt: skip

    def recall() -> float:
        trainer.validate(module, datamodule=dm, verbose=False)
        return float(trainer.callback_metrics["val/recall@1"])

    before = recall()
    trainer.fit(module, datamodule=dm)
    return before, recall()


@pytest.fixture(scope="module")
def fits(synthtown_tiny) -> dict[str, tuple[float, float]]:
    """Val recall@1 untrained and trained, per aggregator: the three fits run once."""
    return {name: _recall_before_and_after(synthtown_tiny, name) for name in FITS}


@pytest.mark.slow
@pytest.mark.parametrize("aggregator", list(FITS))
def test_training_beats_the_untrained_network(fits, aggregator):
    before, after = fits[aggregator]
    print(f"{aggregator}: val recall@1 untrained {before:.3f} -> trained {after:.3f}")
    # measured on the AMD EPYC of this project: gem 0.367 -> 0.600, mixvpr 0.367 -> 0.633,
    # boq 0.300 -> 0.567 (30 queries: one query is 0.033)
    assert after >= before + 0.1


PLACES_ON_TINY = [  # tiny's training section is ~40 m: smaller places, fewer a batch
    "--data.places_per_batch=2",
    "--data.images_per_place=3",
    "--data.place_radius_m=2.5",
    "--data.place_spacing_m=7",
]


@pytest.mark.parametrize("config", ["synthtown_rgb_mixvpr.yaml", "synthtown_seg_boq.yaml"])
def test_the_aggregator_configs_fit_through_the_command_line(synthtown_tiny, tmp_path, config):
    """``semloc fit --config FILE --trainer.max_epochs=1 --trainer.limit_train_batches=2``
    (on tiny, logging under tmp_path): the checkpoint holds the aggregator and its recall."""
    runs = tmp_path / "runs"
    argv = [
        "fit", "--config", str(CONFIGS / config), "--trainer.max_epochs=1",
        "--trainer.limit_train_batches=2", "--trainer.check_val_every_n_epoch=1",
        f"--data.root={synthtown_tiny}", "--data.generate=null", "--data.resplit=true",
        "--data.split_gap_m=10", "--data.image_size=[72,96]", *PLACES_ON_TINY,
        f"--trainer.default_root_dir={runs}", f"--trainer.logger.init_args.save_dir={runs}",
        "--trainer.enable_progress_bar=false",
    ]  # fmt: skip
    assert main(argv) == 0
    [last] = runs.rglob("last.ckpt")
    state = torch.load(last, map_location="cpu", weights_only=False)
    aggregator = config.removesuffix(".yaml").rsplit("_", 1)[1]
    assert state["hyper_parameters"]["aggregator"] == aggregator
    assert any(k.startswith(f"net.{aggregator}.") for k in state["state_dict"])
    assert state["global_step"] == 2
    [best] = runs.rglob("best-*.ckpt")
    assert best.is_file()  # chosen by val/recall@5, as NetVLAD's


def test_a_loss_on_the_other_recipe_is_a_one_line_error(synthtown_tiny, tmp_path, capsys):
    from conftest import one_line_error

    argv = [
        "fit", "--config", str(CONFIGS / "synthtown_rgb_gem.yaml"), "--data.train_on=tuples",
        f"--data.root={synthtown_tiny}", "--data.generate=null", "--data.resplit=true",
        "--data.split_gap_m=10", f"--trainer.default_root_dir={tmp_path}",
        f"--trainer.logger.init_args.save_dir={tmp_path}",
    ]  # fmt: skip
    one_line_error(capsys, argv, "model.init_args.loss multi_similarity trains on", "tuples")
