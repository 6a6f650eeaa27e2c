"""Hybrid-VL_FL (thesis Section 3.5.2): FusionNet shapes and init, descriptor data, training."""

from pathlib import Path

import lightning as L
import numpy as np
import pandas as pd
import pytest
import torch

from semloc.callbacks import RetrievalValidation
from semloc.cli import main
from semloc.data.datamodule import GeoDataModule
from semloc.data.descriptor_data import ConcatenatedDescriptors
from semloc.data.descriptor_store import DescriptorStoreWriter
from semloc.data.readers import read_dataset
from semloc.errors import SemlocInputError
from semloc.models.fusion import FusionNet, flattened_size
from semloc.models.weighted_fusion import WeightedFusionNet
from semloc.tasks.fusion import FusionModule, mine_offline
from semloc.zoo.export import export_network
from semloc.zoo.model import load

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "fusion" / "synthtown.yaml"
SIGNAL, NOISE = 128, 128  # per method: place-dependent dims, then per-image nuisance dims


def test_flattened_size_follows_fig_3_16():
    # 32768 -> conv 200: 32569 -> pool 20/10: 3255 -> conv 30: 3226, x 10 filters
    assert flattened_size(32768, (5, 200), (20, 10), (10, 30)) == 32260
    # 2048 -> 1849 -> 183 -> 154, x 10
    assert flattened_size(2048, (5, 200), (20, 10), (10, 30)) == 1540
    with pytest.raises(SemlocInputError):
        flattened_size(300, (5, 200), (20, 10), (10, 30))


def test_thesis_net_has_the_learnables_of_fig_3_16():
    with torch.device("meta"):  # no memory: 387 M of the weights are fc_1's
        net = FusionNet.thesis(32768)
    # 1005 + 1510 + 387,132,000 + 12,289,024, the "Total Learnables" column of Fig. 3.16
    assert sum(p.numel() for p in net.parameters()) == 399_423_539


def test_thesis_net_shapes_norm_and_glorot_init():
    torch.manual_seed(0)
    net = FusionNet.thesis(2048).eval()
    out = net(torch.randn(3, 2048))
    assert out.shape == (3, 1024)
    assert torch.allclose(out.norm(dim=1), torch.ones(3), atol=1e-5)
    fc1, fc2 = net.head[0], net.head[2]
    assert fc1.weight.shape == (12000, 1540) and fc2.weight.shape == (1024, 12000)
    conv1, conv2 = net.features[0], net.features[3]
    assert conv1.weight.shape == (5, 1, 200) and conv2.weight.shape == (10, 5, 30)
    for layer, fan_in, fan_out in [
        (conv1, 200, 5 * 200),
        (conv2, 5 * 30, 10 * 30),
        (fc1, 1540, 12000),
        (fc2, 12000, 1024),
    ]:
        bound = (6 / (fan_in + fan_out)) ** 0.5  # Glorot uniform: U(-b, b), std b / sqrt(3)
        w = layer.weight
        assert w.abs().max() <= bound
        assert w.std().item() == pytest.approx(bound / 3**0.5, rel=0.05)
        assert not layer.bias.any()
    with pytest.raises(SemlocInputError):
        net(torch.randn(3, 2047))


def _write_stores(data: Path, out: Path) -> list[str]:
    """SD and LD stores of every traversal: random Fourier features of the position
    (learnable signal) followed by strong per-image noise (a nuisance to ignore)."""
    table = read_dataset(data)
    latlon = table.latlon()
    xy = (latlon - latlon.mean(0)) * [111_000.0, 111_000.0 * np.cos(np.radians(latlon[0, 0]))]
    rng = np.random.default_rng(0)
    folders = []
    for method in ("sd", "ld"):
        freqs = rng.normal(0, 1 / 6.0, (2, SIGNAL))  # ~6 m correlation length
        signal = np.cos(xy @ freqs + rng.uniform(0, 2 * np.pi, SIGNAL))
        vectors = np.hstack([signal, rng.normal(0, 1.5, (len(table), NOISE))]).astype(np.float32)
        for name in table.traversals:
            rows = (table.df["traversal"] == name).to_numpy()
            paths = table.df.loc[rows, "path"].tolist()
            meta = dict(
                model_id=method, model_hash="0", modality="synthetic", traversal=name,
                paths=paths, normalisation="none",
            )  # fmt: skip
            with DescriptorStoreWriter(
                out / method / name, len(paths), vectors.shape[1], meta
            ) as writer:
                writer.write(vectors[rows])
        folders.append(str(out / method))
    return folders


@pytest.fixture(scope="module")
def stores(synthtown_tiny, tmp_path_factory) -> list[str]:
    return _write_stores(synthtown_tiny, tmp_path_factory.mktemp("stores"))


def _route(folder: Path) -> tuple[Path, list[str]]:
    """A 900 m straight route, database every 3 m, two query traversals 1 and 2 m
    behind it (empty image files), and its stores: enough places to learn from."""
    rows = []
    for traversal, role, offset in [
        ("reference", "database", 0),
        ("a", "query", 1),
        ("b", "query", 2),
    ]:
        for frame, metre in enumerate(range(offset, 900, 3)):
            path = f"{traversal}/{frame:04d}.png"
            (folder / path).parent.mkdir(exist_ok=True)
            (folder / path).touch()
            rows.append(dict(path=path, lat=36.7 + metre / 111_000, lon=-4.4, traversal=traversal,
                             role=role, frame=frame))  # fmt: skip
    pd.DataFrame(rows).to_csv(folder / "route.csv", index=False)
    return folder / "route.csv", _write_stores(folder / "route.csv", folder / "stores")


@pytest.fixture(scope="module")
def route(tmp_path_factory) -> tuple[Path, list[str]]:
    return _route(tmp_path_factory.mktemp("route"))


def _datamodule(data: Path, stores: list[str], **kw) -> GeoDataModule:
    # tiny's route is ~150 m: a small guard gap so each split holds tuples
    return GeoDataModule(
        str(data), modality="descriptors", descriptor_stores=stores, resplit=True,
        split_gap_m=10, batch_size=10, **kw,
    )  # fmt: skip


def test_descriptor_datamodule_concatenates_by_path(synthtown_tiny, stores):
    dm = _datamodule(synthtown_tiny, stores, train_queries_from=["train", "val"])
    dm.setup()
    database, queries = dm.split("val")
    data = dm.dataset(queries)
    assert data.vectors.shape == (len(queries), 2 * (SIGNAL + NOISE))
    batch = next(iter(dm.loader(database)))
    assert batch["image"].shape[1] == 2 * (SIGNAL + NOISE)
    n_train = sum(len(q) for _, _, q in dm.training_queries())
    assert n_train == len(dm.split("train")[1]) + len(queries)
    assert data.read(0).ndim == 3  # photographs for the retrieval grid
    with pytest.raises(SemlocInputError, match="descriptors"):
        GeoDataModule(str(synthtown_tiny), train_queries_from=["train", "val"])
    with pytest.raises(SemlocInputError, match="never test"):
        _datamodule(synthtown_tiny, stores, train_queries_from=["train", "test"])
    missing = _datamodule(synthtown_tiny, [*stores, str(Path(stores[0]).parent / "none")])
    missing.setup()
    with pytest.raises(SemlocInputError, match="no descriptor store"):
        missing.dataset(queries)


def test_a_row_missing_from_a_store_is_named(synthtown_tiny, tmp_path):
    table = read_dataset(synthtown_tiny).select(traversal="overcast-reference")
    paths = table.df["path"].tolist()[1:]  # the first image is missing
    meta = dict(
        model_id="x", model_hash="0", modality="synthetic", traversal="overcast-reference",
        paths=paths, normalisation="none",
    )  # fmt: skip
    with DescriptorStoreWriter(tmp_path / "overcast-reference", len(paths), 4, meta) as writer:
        writer.write(np.zeros((len(paths), 4), np.float32))
    with pytest.raises(SemlocInputError, match=table.df["path"].iloc[0]):
        ConcatenatedDescriptors([tmp_path]).vectors(table)


def _val_recall(trainer: L.Trainer, module: FusionModule, dm: GeoDataModule) -> float:
    trainer.validate(module, datamodule=dm, verbose=False)
    return float(trainer.callback_metrics["val/recall@1"])


def _recall_before_and_after_fit(
    module: FusionModule, dm: GeoDataModule, epochs: int
) -> tuple[float, float]:
    """Val recall@1 of ``module`` untrained, and after ``epochs`` of fit on ``dm``."""
    trainer = L.Trainer(
        max_epochs=epochs, logger=False, enable_checkpointing=False, enable_progress_bar=False,
        enable_model_summary=False, num_sanity_val_steps=0, check_val_every_n_epoch=100,
        callbacks=[RetrievalValidation(radius_m=5, grid_queries=0)], accelerator="cpu",
    )  # fmt: skip
    before = _val_recall(trainer, module, dm)
    trainer.fit(module, datamodule=dm)
    return before, _val_recall(trainer, module, dm)


@pytest.mark.slow
def test_compact_fusion_learns_to_ignore_the_nuisance(route):
    L.seed_everything(0)
    dm = _datamodule(*route)
    module = FusionModule("compact", in_dim=2 * (SIGNAL + NOISE), tns_m=10, positive_radius_m=5)
    dm.setup()
    module.net.set_input_mean(mine_offline(dm, 10, 5, 10).pool)  # as fit will: a fair baseline
    before, after = _recall_before_and_after_fit(module, dm, epochs=15)
    print(f"val recall@1 untrained {before:.3f} -> trained {after:.3f}")
    assert int(module.tuples.usable.sum()) > 0
    # measured 0.149 -> 0.644 on the CI machine, 0.149 -> 0.392 on another CPU (same code:
    # its BLAS kernels round differently, and 15 epochs amplify it): well above untrained
    assert after > before + 0.2


def test_the_negatives_option_is_checked():
    assert FusionModule("compact", in_dim=512, negatives="semi_hard").hparams.negatives == (
        "semi_hard"
    )
    with pytest.raises(SemlocInputError, match="negatives: one of hard, semi_hard"):
        FusionModule("compact", in_dim=512, negatives="easy")
    with pytest.raises(SemlocInputError, match="optimizer: expected one of 'sgd', 'adamw'"):
        FusionModule("weighted", in_dim=512, optimizer="adam")


def test_fit_through_the_cli_config(synthtown_tiny, stores, tmp_path):
    code = main(
        [
            "fit", "--config", str(CONFIG), f"--data.root={synthtown_tiny}",
            "--data.generate=null", "--data.resplit=true", "--data.split_gap_m=10",
            f"--data.descriptor_stores=[{stores[0]},{stores[1]}]",
            "--model.init_args.tns_m=10", "--model.init_args.positive_radius_m=5",
            "--trainer.max_epochs=1", f"--trainer.default_root_dir={tmp_path}",
            f"--trainer.logger.init_args.save_dir={tmp_path}",
            "--trainer.enable_progress_bar=false",
        ]
    )  # fmt: skip
    assert code == 0
    ckpt = next((tmp_path / "synthtown").rglob("last.ckpt"))
    restored = FusionModule.load_from_checkpoint(ckpt)
    assert restored.net.in_dim == 2 * (SIGNAL + NOISE)


def test_weighted_fusion_starts_at_the_equal_weight_fusion_of_squared_distances():
    torch.manual_seed(0)
    sd, ld = (torch.nn.functional.normalize(torch.randn(2, d), dim=1) for d in (8, 12))
    net = WeightedFusionNet(20)
    fused = net(torch.cat([sd, ld], dim=1))
    by_hand = ((sd[0] - sd[1]).square().sum() + (ld[0] - ld[1]).square().sum()) / 2
    assert (fused[0] - fused[1]).square().sum().item() == pytest.approx(by_hand.item(), rel=1e-5)
    with pytest.raises(SemlocInputError, match=r"expected \(B, 20\)"):
        net(torch.zeros(2, 19))


def test_weighted_fusion_learns_to_turn_the_nuisance_down(route):
    L.seed_everything(0)
    dm = _datamodule(*route)
    module = FusionModule("weighted", in_dim=2 * (SIGNAL + NOISE), tns_m=10, positive_radius_m=5,
                          optimizer="adamw", lr=0.03)  # fmt: skip
    dm.setup()
    before, after = _recall_before_and_after_fit(module, dm, epochs=5)
    scale = module.net.log_scale.detach().view(2, SIGNAL + NOISE)
    signal, nuisance = scale[:, :SIGNAL].mean(1), scale[:, SIGNAL:].mean(1)
    print(f"val recall@1 {before:.3f} -> {after:.3f}; mean s {signal} (signal), {nuisance}")
    assert after > before + 0.1
    assert (nuisance < signal - 0.1).all()  # in both parts


def test_a_weighted_fusion_bundle_describes_as_the_trained_net(tmp_path):
    torch.manual_seed(0)
    net = WeightedFusionNet(24).eval()
    with torch.no_grad():
        net.log_scale.normal_(0, 0.1)
    model = load(export_network(net, tmp_path / "weighted", modality="descriptors"))
    inputs = torch.randn(5, 24)
    assert model.descriptor_dim == 24
    torch.testing.assert_close(model.describe(inputs), net(inputs))
