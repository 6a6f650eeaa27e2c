"""Model zoo: export -> load round trips, checksums, the demo localizer, cards and the CLI.

Real models only: a NetVLAD trained here from the `netvlad-ld-synthtown-tiny` card's
config (which also checks that the card's recalls are reproduced), and the demo bundles
shipped in zoo/.
"""

import json
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import one_line_error
from PIL import Image

from semloc.cli import main
from semloc.errors import SemlocInputError
from semloc.geo import haversine
from semloc.zoo.architectures import build_network
from semloc.zoo.bundle import bundle_digest, read_yaml, write_checksums
from semloc.zoo.card_metrics import evaluate_model
from semloc.zoo.cards import CARDS_DIR, REPO_ZOO, fetch, find_card, home_dir, list_cards
from semloc.zoo.export import export_checkpoint, export_network
from semloc.zoo.localizer import Localizer
from semloc.zoo.localizer_export import export_localizer
from semloc.zoo.map_rows import MapRows
from semloc.zoo.model import input_shape, load
from semloc.zoo.onnx_export import onnx_available

TINY = "netvlad-ld-synthtown-tiny"
LOCALIZER = "localizer-synthtown-small"
REPRODUCE_TOLERANCE = 0.07  # > one query of the 16 tiny validation queries
SAMPLES = REPO_ZOO / "samples"
OVERCAST = next(SAMPLES.glob("overcast-*.png"), SAMPLES / "overcast-missing.png")


@pytest.fixture(scope="module")
def tiny_checkpoint(synthtown_tiny, tmp_path_factory) -> Path:
    """The tiny card's model, trained again from the card's config on SynthTown tiny."""
    card = find_card(TINY)
    runs = tmp_path_factory.mktemp("tiny-fit")
    args = ["fit", "--config", str(REPO_ZOO.parent / card.data["training"]["config"])]
    args += [f"--data.root={synthtown_tiny}", f"--trainer.default_root_dir={runs}"]
    args += [f"--trainer.logger.init_args.save_dir={runs}"]
    assert main(args) == 0
    (best,) = runs.glob("*/version_0/checkpoints/best-*.ckpt")
    return best


@pytest.fixture(scope="module")
def images(synthtown_tiny) -> list[Path]:
    return sorted((synthtown_tiny / "overcast" / "rgb").glob("*.png"))[:3]


def _copy(bundle: Path, tmp_path: Path) -> Path:
    out = tmp_path / bundle.name
    shutil.copytree(bundle, out)
    return out


# ------------------------------------------------------------------ export and load
def test_rebuilding_the_tiny_card_reproduces_its_recalls(
    tiny_checkpoint, synthtown_tiny, images, tmp_path
):
    card = find_card(TINY)
    rebuilt = load(export_checkpoint(tiny_checkpoint, tmp_path / TINY, dtype="float16"))
    measured = evaluate_model(rebuilt, synthtown_tiny, "val")
    measured |= evaluate_model(rebuilt, synthtown_tiny, "test")
    assert set(measured) == set(card.data["metrics"])
    for key, value in card.data["metrics"].items():
        assert measured[key] == pytest.approx(value, abs=REPRODUCE_TOLERANCE), key
    # and the published weights are those this config trains (up to float16 rounding)
    published = load(TINY)
    cos = (rebuilt.describe(images) * published.describe(images)).sum(dim=1)
    assert cos.min() > 0.99
    assert bundle_digest(published.path) == card.data["sha256"]


@pytest.mark.parametrize("modality", ["rgb", "segmentation"])
@pytest.mark.parametrize("shape", [(240, 320, 3), (75, 101, 3), (72, 96, 3)])
def test_inference_resize_is_the_training_transform_value_for_value(modality, shape):
    # the zoo's inputs skip albumentations (a cold start) but must be the training inputs
    from semloc.data.datasets import build_transform
    from semloc.data.resize import input_tensor

    image = np.random.default_rng(sum(shape)).integers(0, 256, shape, dtype=np.uint8)
    expected = build_transform((72, 96), modality=modality)(image=image)["image"]
    assert torch.equal(input_tensor(image, (72, 96), modality), expected)


def test_export_load_round_trip_gives_identical_descriptors(tiny_checkpoint, images, tmp_path):
    from semloc.data.datasets import build_transform
    from semloc.data.images import load_rgb
    from semloc.models.inference import inference_mode
    from semloc.tasks.place_recognition import PlaceRecognitionModule

    bundle = tmp_path / "b"
    assert main(["export", "--ckpt", str(tiny_checkpoint), "--out", str(bundle)]) == 0
    model = load(bundle)
    assert not model.training and model.descriptor_dim == 768
    assert {p.name for p in bundle.iterdir()} == {
        "model.yaml",
        "weights.safetensors",
        "metrics.json",
        "training.yaml",
        "SHA256SUMS",
    }
    module = PlaceRecognitionModule.load_from_checkpoint(tiny_checkpoint, map_location="cpu")
    transform = build_transform((72, 96))
    batch = torch.stack([transform(image=load_rgb(p))["image"] for p in images])
    with torch.no_grad():
        plain = module.eval().net(batch)
    with inference_mode(module.net) as run:  # the path describe takes: same weights, same bits
        expected, first = run(batch), run(batch[:1])
    got = model.describe(images)  # paths
    assert torch.equal(got, expected)
    torch.testing.assert_close(got, plain, rtol=0, atol=1e-6)  # folded BatchNorm: rounding
    arrays = [load_rgb(p) for p in images]
    assert torch.equal(model.describe(arrays), expected)
    assert torch.equal(model.describe(Image.open(images[0])), first)  # same batch, same bits
    assert torch.equal(model.describe(batch), expected)
    metrics = json.loads((bundle / "metrics.json").read_text())
    assert "val/recall@5" in metrics["metrics"] and metrics["epoch"] == 0
    training = read_yaml(bundle / "training.yaml", "echo")
    assert training["model"]["num_clusters"] == 8 and training["data"]["image_size"] == [72, 96]


def test_float16_storage_is_half_the_size_and_close(tiny_checkpoint, images, tmp_path):
    full = load(export_checkpoint(tiny_checkpoint, tmp_path / "f32"))
    half = load(export_checkpoint(tiny_checkpoint, tmp_path / "f16", dtype="float16"))
    sizes = [(m.path / "weights.safetensors").stat().st_size for m in (full, half)]
    assert sizes[1] < 0.55 * sizes[0]
    cos = (full.describe(images) * half.describe(images)).sum(dim=1)
    assert cos.min() > 0.999


@pytest.mark.skipif(not onnx_available(), reason="optional extra [onnx] not installed")
def test_onnx_export_matches_pytorch(tiny_checkpoint, images, tmp_path):
    import onnxruntime

    bundle = export_checkpoint(tiny_checkpoint, tmp_path / "onnx", onnx=True)
    model = load(bundle)
    assert model.spec["onnx"]["max_abs_diff_vs_pytorch"] <= 1e-4
    session = onnxruntime.InferenceSession(str(bundle / "model.onnx"))
    (got,) = session.run(None, {"input": model.preprocess(images).numpy()})
    np.testing.assert_allclose(got, model.describe(images).numpy(), atol=1e-4)


def test_export_refuses_to_replace_a_folder_that_is_not_a_bundle(tiny_checkpoint, tmp_path):
    (tmp_path / "keep.txt").write_text("mine")
    with pytest.raises(SemlocInputError, match="not a zoo bundle"):
        export_checkpoint(tiny_checkpoint, tmp_path)
    assert (tmp_path / "keep.txt").read_text() == "mine"


# ---------------------------------------------------------------------- integrity
def test_one_changed_byte_of_the_weights_is_refused(capsys, tmp_path):
    bundle = _copy(find_card(LOCALIZER).bundle_folder(), tmp_path)
    weights = bundle / "models" / "ld" / "weights.safetensors"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0x01
    weights.write_bytes(bytes(data))
    argv = ["localize", "--bundle", str(bundle), str(OVERCAST)]
    one_line_error(capsys, argv, str(weights), "checksum")
    with pytest.raises(SemlocInputError, match="weights.safetensors: checksum mismatch"):
        load(bundle / "models" / "ld")


def test_a_truncated_file_is_refused(tmp_path):
    bundle = _copy(find_card(TINY).bundle_folder(), tmp_path)
    weights = bundle / "weights.safetensors"
    weights.write_bytes(weights.read_bytes()[:1000])
    with pytest.raises(SemlocInputError, match=r"weights.safetensors: checksum mismatch.*trunc"):
        load(bundle)
    (bundle / "SHA256SUMS").unlink()
    with pytest.raises(SemlocInputError, match="SHA256SUMS: not found"):
        load(bundle)


def test_a_bundle_cannot_name_code_outside_the_allow_list(tmp_path):
    bundle = _copy(find_card(TINY).bundle_folder(), tmp_path)
    spec = (bundle / "model.yaml").read_text()
    (bundle / "model.yaml").write_text(
        spec.replace("class: PlaceRecognitionNet", "class: os.system")
    )
    write_checksums(bundle)  # even with matching checksums
    with pytest.raises(SemlocInputError, match="'os.system' is not a zoo network"):
        load(bundle)


def test_a_bundle_network_is_built_without_random_initialisation():
    """Its weights come from the bundle: building draws no random numbers (the
    initialisers are skipped), the initialisers are back afterwards, even after an
    error, and the loaded model still describes like the card says."""
    folder = find_card(TINY).bundle_folder()
    spec = read_yaml(folder / "model.yaml", "model description")
    initialisers = {name: getattr(torch.nn.init, name) for name in dir(torch.nn.init)}
    torch.manual_seed(0)
    build_network(spec["class"], spec["architecture"], folder / "model.yaml")
    after_build = torch.rand(4)
    torch.manual_seed(0)
    assert torch.equal(after_build, torch.rand(4))
    with pytest.raises(SemlocInputError, match="bad architecture arguments"):
        build_network(spec["class"], {**spec["architecture"], "nonsense": 1}, folder)
    assert {name: getattr(torch.nn.init, name) for name in dir(torch.nn.init)} == initialisers
    torch.manual_seed(0)
    torch.nn.Conv2d(3, 8, 3)  # an ordinary module still draws its initial weights
    assert not torch.equal(after_build, torch.rand(4))
    model = load(folder)
    assert model.describe(torch.zeros(1, *input_shape(model.spec))).isfinite().all()


def test_the_map_rows_are_the_map_tables_and_a_broken_manifest_is_named(tmp_path):
    localizer = Localizer.load("localizer-synthtown-small")
    rows, manifest = localizer.map_rows, localizer.map_rows.manifest
    assert rows._table is None  # no table (no pandas) until something asks for it
    table = localizer.table
    assert rows.paths == table.paths() and len(rows) == len(table) == 408
    np.testing.assert_array_equal(np.stack([rows.lat, rows.lon], axis=1), table.latlon())
    lines = manifest.read_text().splitlines()
    header = lines[0].split(",")
    broken = tmp_path / "manifest.csv"
    broken.write_text("\n".join([",".join(c for c in header if c != "lon"), *lines[1:3]]))
    with pytest.raises(SemlocInputError, match=rf"^{broken}: missing column\(s\) lon$"):
        MapRows.read(broken)
    cells = lines[2].split(",")
    cells[header.index("lat")] = "north"
    broken.write_text("\n".join([lines[0], lines[1], ",".join(cells)]))
    with pytest.raises(SemlocInputError, match="field 'lat' is not a number in row 1 .'north'."):
        MapRows.read(broken)
    broken.write_text(lines[0] + "\n")
    with pytest.raises(SemlocInputError, match="no images"):
        MapRows.read(broken)


@pytest.mark.parametrize("lat", ["nan", "999", "inf", ""])
def test_a_map_row_without_a_position_is_refused_by_localize(lat, tmp_path, capsys):
    bundle = _copy(REPO_ZOO / "bundles" / LOCALIZER, tmp_path)
    manifest = bundle / "map" / "manifest.csv"
    lines = manifest.read_text().splitlines()
    cells = lines[3].split(",")
    cells[lines[0].split(",").index("lat")] = lat
    manifest.write_text("\n".join([*lines[:3], ",".join(cells), *lines[4:]]) + "\n")
    write_checksums(bundle)  # a consistent bundle: only the position is wrong
    argv = ["localize", "--bundle", str(bundle), "--json", str(OVERCAST)]
    one_line_error(capsys, argv, f"{manifest}: row 2", "a localizer's map needs finite WGS84")


def test_a_model_of_another_descriptor_dim_is_refused_by_the_index(tmp_path):
    bundle = _copy(find_card(LOCALIZER).bundle_folder(), tmp_path)
    tiny = load(TINY)
    localizer = Localizer.load(bundle)
    with pytest.raises(SemlocInputError, match=r"expected shape \(m, 256\) to match the index"):
        localizer.indexes["ld"].search(tiny.describe(OVERCAST).numpy())
    shutil.rmtree(bundle / "models" / "ld")
    shutil.copytree(tiny.path, bundle / "models" / "ld")
    write_checksums(bundle)
    with pytest.raises(SemlocInputError, match=r"ld-index: index built for .*256-d.*768-d"):
        Localizer.load(bundle)


# ---------------------------------------------------------------------- localizing
def test_demo_localizer_finds_an_overcast_query_within_25_m():
    truth = {s["file"]: s for s in json.loads((SAMPLES / "samples.json").read_text())}
    name = next(f for f, s in truth.items() if s["traversal"] == "overcast")
    localizer = Localizer.load(LOCALIZER)
    result = localizer.localize(SAMPLES / name, k=5)
    assert haversine(result.lat, result.lon, truth[name]["lat"], truth[name]["lon"]) <= 25.0
    assert len(result.matches) == 5 and set(result.candidates) == {
        "ld_netvlad",
        "sd_netvlad",
        "hybrid_dl",
    }
    assert all(len(c) == localizer.k for c in result.candidates.values())
    assert result.matches[0] == result.candidates["hybrid_dl"][0]
    distances = [m.distance for m in result.candidates["ld_netvlad"]]
    assert distances == sorted(distances)


def test_localize_cli_prints_the_stable_json_and_draws(capsys, tmp_path):
    images = sorted(str(p) for p in SAMPLES.glob("*.png"))[:2]
    viz = tmp_path / "viz.png"
    argv = ["localize", "--bundle", LOCALIZER, "--json", "--k", "3"]
    assert main([*argv, "--viz", str(viz), *images]) == 0
    many = json.loads(capsys.readouterr().out)
    assert isinstance(many, list) and len(many) == 2
    assert Image.open(viz).size[0] > 300
    assert main([*argv, images[0]]) == 0
    one = json.loads(capsys.readouterr().out)
    assert one == many[0]
    assert set(one) == {"lat", "lon", "matches"} and len(one["matches"]) == 3
    assert all(set(m) == {"path", "lat", "lon", "distance"} for m in one["matches"])


def test_feature_level_localizer_with_a_fusion_network(synthtown_tiny, tmp_path):
    from semloc.models.fusion import FusionNet

    models = [
        find_card(LOCALIZER).bundle_folder() / "models" / r for r in ("segmentation", "ld", "sd")
    ]
    torch.manual_seed(0)
    fl = export_network(FusionNet.compact(512), tmp_path / "fl", modality="descriptors")
    out = export_localizer(*models, synthtown_tiny, tmp_path / "loc", fusion_model=fl, k=5)
    localizer = Localizer.load(out)
    assert localizer.spec["fusion"]["method"] == "feature"
    result = localizer.localize(next((synthtown_tiny / "overcast" / "rgb").glob("*.png")), k=2)
    assert (
        set(result.candidates) == {"ld_netvlad", "sd_netvlad", "hybrid_fl"}
        and len(result.matches) == 2
    )
    assert json.loads((out / "metrics.json").read_text())["fused"]["recall@N"]


def test_adaptive_localizer_exports_its_weight_model_and_answers_like_a_fresh_fit(
    synthtown_tiny, tmp_path
):
    from semloc.retrieval.list_fusion.adaptive import AdaptiveFusion

    models = [
        find_card(LOCALIZER).bundle_folder() / "models" / r for r in ("segmentation", "ld", "sd")
    ]
    out = export_localizer(*models, synthtown_tiny, tmp_path / "loc", rule="adaptive", k=5)
    localizer = Localizer.load(out)
    fusion = localizer.spec["fusion"]
    assert fusion["method"] == "decision" and fusion["rule"] == "adaptive"
    model = AdaptiveFusion.from_dict(fusion["adaptive"])
    assert fusion["w"] == model.fixed_w and model.grid[0] == 0.0
    image = next((synthtown_tiny / "night" / "rgb").glob("*.png"))
    result = localizer.localize(image, k=2)
    assert set(result.candidates) == {"ld_netvlad", "sd_netvlad", "hybrid_adaptive"}
    # the fused list is the adaptive rule over the reference population + this query
    found = localizer.search(localizer.describe(image))
    assert result.matches[0].index == int(found["fused"].indices[0, 0])


def test_a_localizer_exported_with_rerank_scores_and_localizes_reranked(synthtown_tiny, tmp_path):
    from semloc.retrieval.rerank.options import RerankOptions

    models = [
        find_card(LOCALIZER).bundle_folder() / "models" / r for r in ("segmentation", "ld", "sd")
    ]
    options = RerankOptions(matcher="sift", k=5)
    out = export_localizer(*models, synthtown_tiny, tmp_path / "loc", k=5, rerank=options)
    metrics = json.loads((out / "metrics.json").read_text())
    fused, reranked = metrics["fused"]["recall@N"], metrics["fused+rerank-sift"]["recall@N"]
    # re-ranking reorders the top 5 only: what is in them (recall@5) cannot change
    assert reranked["5"] == fused["5"] and 0 < fused["5"] <= 1, (fused, reranked)
    section = read_yaml(out / "localizer.yaml", "localizer")["rerank"]
    assert section["options"]["rule"] == "mixed" and 0.0 <= section["options"]["w"] <= 1.0
    assert section["w_source"].startswith("fitted on") and "validation" in section["w_source"]
    grid = section["validation_recall@1"]
    assert grid[str(section["options"]["w"])] == max(grid.values())  # the w it chose is best
    localizer = Localizer.load(out)
    assert localizer.reranker is not None and localizer.reranker.options.rule == "mixed"
    result = localizer.localize(next((synthtown_tiny / "night" / "rgb").glob("*.png")), k=5)
    assert result.verified is not None and result.verified.matcher == "sift"
    assert result.verified.inliers == result.matches[0].inliers


def test_a_card_runs_at_another_input_size_by_name(synthtown_tiny, capsys, tmp_path):
    card = load(TINY)
    bigger = load(f"{TINY}@96x128")
    assert card.image_size == (72, 96) and not card.resized
    assert bigger.image_size == (96, 128) and bigger.resized and bigger.net is not card.net
    image = next((synthtown_tiny / "overcast" / "rgb").glob("*.png"))
    assert bigger.preprocess(image).shape == (1, 3, 96, 128)
    ours, theirs = card.describe(image), bigger.describe(image)
    assert ours.shape == theirs.shape and not torch.allclose(ours, theirs, atol=1e-4)
    assert load(TINY).image_size == (72, 96)  # the card itself is unchanged
    out = tmp_path / "sizes"
    argv = ["evaluate", "--data", str(synthtown_tiny), "--methods", TINY]
    one_line_error(capsys, [*argv, f"{TINY}@8x99999", "--out", str(out)], "image sides must be")
    assert main([*argv, f"{TINY}@96x128", "--out", str(out)]) == 0
    methods = json.loads((out / "report.json").read_text())["methods"]
    assert set(methods) == {TINY, f"{TINY}@96x128"}


# ---------------------------------------------------------------------------- cards
def test_zoo_list_json_lists_every_card(capsys):
    assert main(["zoo", "list", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    names = {c["name"] for c in listed}
    assert {TINY, LOCALIZER, "deeplab-synthtown-small", "netvlad-sd-synthtown-small"} <= names
    assert {"deeplab-camvid", "netvlad-ld-imagenet", "netvlad-sd-camvid"} <= names  # real-world
    assert names == {c.name for c in list_cards()}
    for entry in listed:
        assert {"name", "task", "size", "sha256", "metrics"} <= set(entry)
        folder = find_card(entry["name"]).bundle_folder()
        assert bundle_digest(folder) == entry["sha256"] and entry["bundle"] == str(folder)
    shipped = (TINY, LOCALIZER, "deeplab-camvid")  # the bundles in zoo/bundles/
    assert sum(c["size"] for c in listed if c["name"] in shipped) < 20e6


def test_the_cards_are_package_data_and_none_is_left_in_the_repository_zoo():
    """One place for the cards: the package (a wheel carries them), not the top-level zoo/."""
    assert {c.path.parent for c in list_cards()} == {CARDS_DIR}
    stray = sorted(p.name for p in REPO_ZOO.glob("*.yaml"))
    assert not stray, (
        f"cards in zoo/ are not read: move {stray} to semloc/zoo/model_cards/ and prefix "
        "their weights.path with ../../../zoo/"
    )


def test_semloc_home_defaults_to_the_xdg_cache(tmp_path, monkeypatch):
    monkeypatch.delenv("SEMLOC_HOME", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert home_dir() == tmp_path / "xdg" / "semloc"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path))
    assert home_dir() == tmp_path / ".cache" / "semloc"
    monkeypatch.setenv("SEMLOC_HOME", str(tmp_path / "mine"))
    assert home_dir() == tmp_path / "mine"
    assert find_card(TINY).home_folder == tmp_path / "mine" / "zoo" / TINY


def test_a_path_cards_bundle_comes_from_semloc_home_when_not_beside_the_card(
    capsys, tmp_path, monkeypatch
):
    """What an installed wheel sees: the packaged card, no zoo/bundles/ beside it. The
    error says where to place the bundle; placed there, it loads, verified by the card."""
    home = tmp_path / "home"
    monkeypatch.setenv("SEMLOC_HOME", str(home))
    checkout = find_card(TINY)
    cards = tmp_path / "cards"
    cards.mkdir()
    shutil.copy(checkout.path, cards)
    monkeypatch.setenv("SEMLOC_ZOO", str(cards))
    placed = home / "zoo" / TINY
    needles = (f"{placed}/ ($SEMLOC_HOME/zoo/{TINY}/)", f"zoo/bundles/{TINY}")
    one_line_error(capsys, ["zoo", "fetch", TINY], *needles)
    with pytest.raises(SemlocInputError, match=re.escape(needles[0])):
        load(TINY)
    shutil.copytree(checkout.path_folder, placed)
    assert load(TINY).path == placed
    assert checkout.bundle_folder() == checkout.path_folder  # beside the card comes first
    assert fetch(TINY) == placed
    (placed / "metrics.json").write_text("{}")  # another bundle than the card's
    write_checksums(placed)
    with pytest.raises(SemlocInputError, match=f"does not match {checkout.data['sha256']}"):
        load(TINY)


def test_the_camvid_segmenter_labels_real_street_photographs(shared_data):
    """On CamVid test images, the CamVid card's pixel accuracy is far above the SynthTown
    segmenter's, and its card's mIoU is what its bundle gives on those images' classes."""
    from semloc.data.images import load_label, load_rgb
    from semloc.data.palette import VOID
    from semloc.data.readers import read_dataset

    table = read_dataset(shared_data / "camvid")
    test = table.subset(table.column("split") == "test")
    rows = np.linspace(0, len(test) - 1, 6).astype(int)
    images = [load_rgb(test.absolute("path")[i]) for i in rows]
    truths = [load_label(test.absolute("label_path")[i]) for i in rows]

    def accuracy(card: str) -> float:
        masks = load(card).segment(images)
        hits = sum(int((m == t)[t != VOID].sum()) for m, t in zip(masks, truths, strict=True))
        return hits / sum(int((t != VOID).sum()) for t in truths)

    camvid, synthetic = accuracy("deeplab-camvid"), accuracy("deeplab-synthtown-small")
    assert camvid > 0.8 and camvid > synthetic + 0.2
    metrics = read_yaml(find_card("deeplab-camvid").path, "card")["metrics"]
    assert metrics["test/images"] == len(test) and 0.5 < metrics["test/miou"] < 0.7


@pytest.mark.slow
def test_the_real_world_cards_give_their_corridor_recall_and_beat_the_synthtown_ld(
    shared_data, tmp_path
):
    """The real-world cards' recalls are what ``semloc evaluate`` gives on the real Corridor
    set; ImageNet features with CamVid centroids beat the SynthTown-trained LD there."""
    ld, sd = "netvlad-ld-imagenet", "deeplab-camvid+netvlad-sd-camvid"
    out = tmp_path / "corridor"
    argv = ["evaluate", "--data", str(shared_data / "vpr" / "corridor"), "--methods", ld, sd]
    assert main([*argv, "netvlad-ld-synthtown-small", "--out", str(out)]) == 0
    methods = json.loads((out / "report.json").read_text())["methods"]
    r1 = {m: v["recall@n"]["1"] for m, v in methods.items()}
    for method, card in ((ld, ld), (sd, "netvlad-sd-camvid")):
        metrics = read_yaml(find_card(card).path, "card")["metrics"]
        assert r1[method] == pytest.approx(metrics["corridor/recall@1"], abs=1e-4)
    assert r1[ld] > r1["netvlad-ld-synthtown-small"] + 0.1
    # the two fused on a VPR-Bench folder (no positions: Recall@N only), W or its fallback
    assert main([*argv, "--fuse", "linear", "--out", str(tmp_path / "fused")]) == 0
    report = json.loads((tmp_path / "fused" / "report.json").read_text())
    hybrid = f"linear({ld} + {sd})"
    assert set(report["methods"][hybrid]["recall@n"]) >= {"1", "5", "10"}
    assert not report["methods"][hybrid]["top1_recall@d"]
    record = report["hybrids"][hybrid]
    assert 0.0 <= record["w_selected"] <= 1.0 and record["fallback"] in (None, "ld", "sd")


def test_fetch_of_a_url_fails_offline_with_one_line(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("SEMLOC_HOME", str(tmp_path / "home"))
    card = read_yaml(find_card(TINY).path, "card")
    card |= {"name": "big", "weights": {"url": "https://example.invalid/big.tar.gz"}}
    card["weights"]["archive_sha256"] = "0" * 64
    zoo = tmp_path / "zoo"
    zoo.mkdir()
    (zoo / "big.yaml").write_text(json.dumps(card))
    start = time.perf_counter()
    argv = ["zoo", "fetch", "big", "--zoo", str(zoo), "--timeout", "3"]
    needles = ("https://example.invalid/big.tar.gz", "download failed", str(tmp_path / "home"))
    one_line_error(capsys, argv, *needles)
    assert time.perf_counter() - start < 15
    with pytest.raises(SemlocInputError, match="semloc zoo fetch big"):
        load("big", zoo=zoo)


def test_fetch_downloads_verifies_and_unpacks_a_url_bundle(tmp_path, monkeypatch):
    """A card may give a path and a url: with no bundle at the path (an installed wheel),
    the url's archive is fetched into $SEMLOC_HOME/zoo/<name>."""
    import hashlib
    import tarfile

    monkeypatch.setenv("SEMLOC_HOME", str(tmp_path / "home"))
    source = find_card(TINY).bundle_folder()
    archive = tmp_path / "tiny.tar.gz"
    with tarfile.open(archive, "w:gz") as tar:
        for path in sorted(source.iterdir()):
            tar.add(path, arcname=path.name)
    card = read_yaml(find_card(TINY).path, "card") | {"name": "remote"}
    card["weights"] = {
        "path": "bundles/remote",
        "url": archive.as_uri(),
        "archive_sha256": hashlib.sha256(archive.read_bytes()).hexdigest(),
    }
    zoo = tmp_path / "zoo"
    zoo.mkdir()
    (zoo / "remote.yaml").write_text(json.dumps(card))
    with pytest.raises(SemlocInputError, match="semloc zoo fetch remote"):
        load("remote", zoo=zoo)
    folder = fetch("remote", zoo)
    assert folder == tmp_path / "home" / "zoo" / "remote"
    assert load("remote", zoo=zoo).descriptor_dim == 768
    assert sorted(p.name for p in folder.parent.iterdir()) == ["remote"]  # no leftovers
