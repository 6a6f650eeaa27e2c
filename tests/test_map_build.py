"""`semloc map build`: localizer bundles from a folder of geo-tagged photos, without training.

Real things only: JPEGs written with EXIF GPS tags from SynthTown `tiny` frames, the zoo's
models (the tiny LD card, the demo localizer's segmenter and SD model), the real command
line, and interruptions by a real SIGTERM.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import one_line_error
from PIL import Image
from test_vpr_readers import _dms, gps_exif

from semloc.cli import main
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.geo import haversine
from semloc.io import OUTPUT_MARKER
from semloc.models.aggregators import build_place_recognition_net
from semloc.signals import Interrupted
from semloc.zoo.bundle import read_yaml, write_checksums
from semloc.zoo.export import export_network
from semloc.zoo.localizer import Localizer
from semloc.zoo.mapbuild import BuiltMap, build_map
from semloc.zoo.model import load
from semloc.zoo.serve import localize_to_json

BUNDLES = Path(__file__).resolve().parents[1] / "zoo" / "bundles"
DEMO = BUNDLES / "localizer-synthtown-small" / "models"
SEGMENTER, SD_PCA = DEMO / "segmentation", DEMO / "sd"  # the SD model has a PCA projection
TINY = BUNDLES / "netvlad-ld-synthtown-tiny"  # K = 8, 72 x 96 input, no PCA
PHOTOS = 6
MODELS = ["--ld", str(TINY), "--sd", str(SD_PCA), "--segmenter", str(SEGMENTER)]


def _position(i: int) -> tuple[float, float]:
    """Photo i's EXIF position, 48°51'(29.6 + i)"N 2°17'40.2"E, in decimal degrees."""
    return 48 + 51 / 60 + (29.6 + i) / 3600, 2 + 17 / 60 + 40.2 / 3600


def _write_photos(folder: Path, frames: list[Path], tagged: list[bool]) -> Path:
    """One JPEG per frame, IMG_000i.jpg, with EXIF GPS position i where ``tagged``."""
    folder.mkdir(parents=True)
    for i, (frame, gps) in enumerate(zip(frames, tagged, strict=True)):
        tags = gps_exif(_dms(48, 51, 296 + 10 * i), "N", _dms(2, 17, 402), "E") if gps else None
        image = Image.open(frame).convert("RGB")
        image.save(folder / f"IMG_{i:04d}.jpg", quality=95, **({"exif": tags} if gps else {}))
    return folder


@pytest.fixture(scope="module")
def frames(synthtown_tiny) -> list[Path]:
    """Six distinct places: every 8th frame of the `tiny` reference traversal."""
    return sorted((synthtown_tiny / "overcast-reference" / "rgb").glob("*.png"))[::8][:PHOTOS]


@pytest.fixture(scope="module")
def photos(frames, tmp_path_factory) -> Path:
    return _write_photos(tmp_path_factory.mktemp("phone") / "phone", frames, [True] * PHOTOS)


@pytest.fixture(scope="module")
def cli_bundle(photos, tmp_path_factory) -> Path:
    """A bundle built by the real command line."""
    out = tmp_path_factory.mktemp("built") / "map"
    argv = ["map", "build", "--images", str(photos), *MODELS, "--out", str(out), "--k", "3"]
    assert main(argv) == 0
    return out


@pytest.fixture(scope="module")
def tiny_sd(tmp_path_factory) -> Path:
    """An SD bundle without PCA: the tiny card's network exported for colour-coded masks."""
    tiny = load(TINY)
    out = tmp_path_factory.mktemp("sd") / "tiny-sd"
    return export_network(tiny.net, out, modality="segmentation", image_size=tiny.image_size)


def _build(photos: Path, out: Path, **options) -> BuiltMap:
    settings = {"ld": TINY, "sd": SD_PCA, "segmenter": SEGMENTER, "k": 3, "progress": False}
    return build_map(out, images=photos, **(settings | options))


# ----------------------------------------------------------------- build and localize
def test_a_map_image_localizes_to_its_own_position(cli_bundle, photos, capsys):
    assert not cli_bundle.with_name("map.partial").exists()  # the work folder is gone
    query = photos / "IMG_0002.jpg"
    assert main(["localize", "--bundle", str(cli_bundle), "--json", "--k", "2", str(query)]) == 0
    found = json.loads(capsys.readouterr().out)
    assert set(found) == {"lat", "lon", "matches"} and len(found["matches"]) == 2
    assert found["matches"][0]["path"] == "IMG_0002.jpg"
    assert haversine(found["lat"], found["lon"], *_position(2)) < 0.01
    other = Localizer.load(cli_bundle).localize(photos / "IMG_0005.jpg", k=1)
    assert haversine(other.lat, other.lon, *_position(5)) < 0.01


def test_the_manifest_holds_the_exif_positions(cli_bundle):
    table = GeoImageTable.load(cli_bundle / "map" / "manifest.csv", check_files=False)
    assert table.paths() == [f"IMG_{i:04d}.jpg" for i in range(PHOTOS)]
    # 48°51'29.6"N 2°17'40.2"E = 48 + 51/60 + 29.6/3600, 2 + 17/60 + 40.2/3600
    assert table.latlon()[0] == pytest.approx([48.858222222, 2.294500000], abs=1e-9)
    assert table.latlon() == pytest.approx(np.array([_position(i) for i in range(PHOTOS)]))


def test_the_bundle_records_its_defaults_and_no_recall(cli_bundle):
    fusion = read_yaml(cli_bundle / "localizer.yaml", "localizer")["fusion"]
    assert fusion["w"] == 0.1 and fusion["w_source"] == "default" and fusion["k"] == 3
    assert fusion["reference_queries"] == f"{PHOTOS} map images, self excluded"
    with np.load(cli_bundle / "fusion_reference.npz") as reference:
        for method in ("ld", "sd"):
            indices = reference[f"{method}_indices"]
            assert indices.shape == (PHOTOS, 3)  # K + 1 searched, the image itself dropped
            assert (indices != np.arange(PHOTOS)[:, None]).all()
    metrics = json.loads((cli_bundle / "metrics.json").read_text())
    assert metrics["queries"] == 0 and metrics["map_images"] == PHOTOS
    assert not any("recall" in key for key in metrics)


# ----------------------------------------------------------------------- re-ranking
@pytest.fixture(scope="module")
def rerank_bundle(photos, tmp_path_factory) -> Path:
    """A bundle whose map's SIFT features are stored: its localizer re-ranks by inliers."""
    out = tmp_path_factory.mktemp("reranked") / "map"
    argv = ["map", "build", "--images", str(photos), *MODELS, "--out", str(out), "--k", "3"]
    assert main([*argv, "--rerank", "sift"]) == 0
    return out


def test_a_rerank_bundle_names_the_inliers_of_its_choice(rerank_bundle, photos, capsys):
    spec = read_yaml(rerank_bundle / "localizer.yaml", "localizer")
    assert spec["rerank"]["options"]["matcher"] == "sift" and spec["rerank"]["options"]["k"] == 3
    query = photos / "IMG_0002.jpg"
    assert main(["localize", "--bundle", str(rerank_bundle), "--json", "--k", "3", str(query)]) == 0
    found = json.loads(capsys.readouterr().out)
    assert found["reranked_by"] == "sift" and found["matches"][0]["path"] == "IMG_0002.jpg"
    inliers = [m["inliers"] for m in found["matches"]]
    # the map image itself (re-encoded JPEG of the same frame) has by far the most inliers
    assert found["inliers"] == inliers[0] and inliers[0] >= 50 and inliers == sorted(inliers)[::-1]
    assert inliers[0] > 3 * max(inliers[1:]), inliers
    localizer = Localizer.load(rerank_bundle)
    assert localize_to_json(localizer, query.read_bytes(), 3) == found  # what serve answers
    result = localizer.localize(query, k=3)
    assert result.verified is not None and result.verified.inliers == inliers[0]
    pixels = torch.from_numpy(np.asarray(Image.open(query).convert("RGB")).copy())
    as_tensor = localizer.localize(pixels.permute(2, 0, 1)[None].float() / 255, k=3)
    assert [m.inliers for m in as_tensor.matches] == inliers  # a float tensor, same bytes
    assert result.verified.query_points.shape == result.verified.map_points.shape
    assert set(result.candidates) == {
        "ld_netvlad",
        "sd_netvlad",
        "hybrid_dl",
        "hybrid_dl+rerank-sift",
    }


def _lime_pixels(bundle: Path, query: Path, figure: Path) -> int:
    argv = ["localize", "--bundle", str(bundle), "--k", "3", "--viz", str(figure), str(query)]
    assert main(argv) == 0
    drawn = np.asarray(Image.open(figure).convert("RGB")).astype(int)
    return int(((drawn[..., 1] > 200) & (drawn[..., 0] < 80) & (drawn[..., 2] < 80)).sum())


def test_a_rerank_bundle_draws_its_verified_matches(rerank_bundle, cli_bundle, photos, tmp_path):
    query = photos / "IMG_0001.jpg"
    lines = _lime_pixels(rerank_bundle, query, tmp_path / "matches.png")
    plain = _lime_pixels(cli_bundle, query, tmp_path / "plain.png")  # no local features
    assert lines > 100 and plain < 10, (lines, plain)


def test_a_changed_feature_store_or_bad_rerank_options_are_one_line(
    rerank_bundle, photos, tmp_path, capsys
):
    broken = tmp_path / "broken"
    shutil.copytree(rerank_bundle, broken)
    store = broken / "map" / "local-features.npy"
    data = bytearray(store.read_bytes())
    data[-1] ^= 1
    store.write_bytes(bytes(data))
    query = str(photos / "IMG_0001.jpg")
    one_line_error(capsys, ["localize", "--bundle", str(broken), query], "local-features")
    semantic = tmp_path / "semantic"
    shutil.copytree(rerank_bundle, semantic)
    spec = semantic / "localizer.yaml"
    spec.write_text(spec.read_text().replace("semantic: none", "semantic: filter"))
    write_checksums(semantic)
    one_line_error(capsys, ["localize", "--bundle", str(semantic), query], "re-ranks plainly")
    argv = ["map", "build", "--images", str(photos), *MODELS, "--out", str(tmp_path / "m")]
    one_line_error(capsys, [*argv, "--k", "3", "--rerank", "sift", "--rerank-k", "4"], "--rerank-k")
    one_line_error(capsys, [*argv, "--rerank-k", "2"], "--rerank-k: give --rerank")


def test_a_map_built_at_another_input_size_localizes_at_that_size(photos, tmp_path):
    built = _build(photos, tmp_path / "sized", ld=f"{TINY}@96x128")
    spec = read_yaml(built.path / "localizer.yaml", "localizer")
    assert spec["image_sizes"] == {"ld": [96, 128]}
    localizer = Localizer.load(built.path)
    assert localizer.models["ld"].image_size == (96, 128)
    assert localizer.indexes["ld"].meta["image_size"] == [96, 128]
    assert localizer.localize(photos / "IMG_0003.jpg", k=1).matches[0].path == "IMG_0003.jpg"
    (built.path / "localizer.yaml").write_text(
        (built.path / "localizer.yaml").read_text().replace("- 96\n", "- 120\n")
    )
    write_checksums(built.path)
    with pytest.raises(SemlocInputError, match="index built from 96x128 images"):
        Localizer.load(built.path)


# ------------------------------------------------------------------------- resuming
def _sigterm_after_first_chunk(calls: list[int]):
    def hook(rows_done: int, total: int) -> None:
        calls.append(rows_done)
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGTERM)  # as `kill` does; the build takes it

    return hook


def test_an_interrupted_build_resumes_where_it_stopped(photos, tmp_path):
    out, calls = tmp_path / "map", []
    with pytest.raises(Interrupted) as stopped:
        _build(photos, out, batch_size=2, on_chunk=_sigterm_after_first_chunk(calls))
    assert stopped.value.exit_code == 143 and not out.exists()
    work = tmp_path / "map.partial"
    assert (work / OUTPUT_MARKER).is_file()  # semloc's: the rerun may resume and delete it
    for method in ("ld", "sd"):
        assert json.loads((work / f"{method}.npy.progress").read_text())["rows_done"] == 2

    calls.clear()
    _build(photos, out, batch_size=2, on_chunk=lambda done, total: calls.append(done))
    assert calls == [4, 6]  # the first chunk was not described again
    assert json.loads((out / "metrics.json").read_text())["described_this_run"] == 4
    assert not work.exists()
    straight = _build(photos, tmp_path / "straight", batch_size=2).path
    for method in ("ld", "sd"):
        resumed = np.load(out / "map" / f"{method}.npy")
        assert np.array_equal(resumed, np.load(straight / "map" / f"{method}.npy"))
    assert Localizer.load(out).localize(photos / "IMG_0001.jpg", k=1).matches[0].distance == 0


def test_a_rerun_with_other_models_or_images_starts_over(frames, tmp_path):
    photos = _write_photos(tmp_path / "photos", frames, [True] * PHOTOS)
    out, calls = tmp_path / "map", []
    with pytest.raises(Interrupted):
        _build(photos, out, batch_size=2, on_chunk=_sigterm_after_first_chunk(calls))
    calls.clear()
    stop = _sigterm_after_first_chunk(calls)
    with pytest.raises(Interrupted):  # another LD model: its partial rows are not reused
        _build(photos, out, batch_size=2, ld=DEMO / "ld", on_chunk=stop)
    assert calls == [2]
    touched = photos / "IMG_0003.jpg"
    stat = touched.stat()
    os.utime(touched, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))  # a replaced photo
    calls.clear()
    _build(photos, out, batch_size=2, ld=DEMO / "ld", on_chunk=lambda d, t: calls.append(d))
    assert calls == [2, 4, 6]


def test_a_users_folder_named_like_the_work_folder_is_refused_and_kept(photos, tmp_path, capsys):
    out, partial = tmp_path / "usermap", tmp_path / "usermap.partial"
    argv = ["map", "build", "--images", str(photos), *MODELS, "--out", str(out), "--k", "3"]
    partial.mkdir()
    for files in ({}, {"thesis.tex": "my own work\n"}):  # empty too: a finished build deletes it
        for name, text in files.items():
            (partial / name).write_text(text)
        one_line_error(capsys, argv, f"{partial}: exists and is not map build's work folder")
        assert {p.name: p.read_text() for p in partial.iterdir()} == files
    assert not out.exists()


def test_a_full_disk_while_writing_the_bundle_is_one_line_and_resumable(photos, tmp_path, capsys):
    out = tmp_path / "map"
    argv = ["map", "build", "--images", str(photos), *MODELS, "--out", str(out), "--k", "3"]

    def disk_full(*args, **kwargs):  # the copy of the model bundles into the new bundle
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(shutil, "copy2", disk_full)
        assert main(argv) == 2
    *progress, error = capsys.readouterr().err.strip().splitlines()  # the bar, then one line
    assert error.startswith(f"semloc: error: {out}: no space left on device (")
    assert "MB free in" in error and not any("Traceback" in line for line in progress)
    assert not out.exists() and (tmp_path / "map.partial" / OUTPUT_MARKER).is_file()
    assert main(argv) == 0  # the rerun finishes from the stored descriptors


# ------------------------------------------------------------------------ centroids
def test_fit_centroids_lowers_k_to_what_the_map_supports(photos, tiny_sd, tmp_path, capsys):
    out = tmp_path / "refit"
    models = ["--ld", str(TINY), "--sd", str(tiny_sd), "--segmenter", str(SEGMENTER)]
    argv = ["map", "build", "--images", str(photos), *models, "--out", str(out), "--k", "3"]
    assert main([*argv, "--fit-centroids", "--w", "0.2"]) == 0
    printed = capsys.readouterr().out
    # 6 photos x 30 local features (a 5 x 6 feature map at 72 x 96) = 180 // 39 = 4 centroids
    assert "ld: NetVLAD centroids refitted on 6 map images (--fit-centroids), K 8 -> 4" in printed
    spec = read_yaml(out / "localizer.yaml", "localizer")
    for role in ("ld", "sd"):
        assert spec["centroids"][role]["num_clusters"] == {"from": 8, "to": 4}
    assert spec["fusion"]["w"] == 0.2 and spec["fusion"]["w_source"] == "given"
    localizer = Localizer.load(out)
    assert localizer.models["ld"].descriptor_dim == 4 * 96
    assert localizer.models["ld"].weights_sha256 != load(TINY).weights_sha256
    result = localizer.localize(photos / "IMG_0004.jpg", k=1)
    assert haversine(result.lat, result.lon, *_position(4)) < 0.01


def test_an_uninitialised_netvlad_is_refitted_unasked(photos, tmp_path):
    torch.manual_seed(0)
    fresh = build_place_recognition_net("mobilenet_v2_stage5", num_clusters=8)
    sd = export_network(fresh, tmp_path / "fresh-sd", modality="segmentation", image_size=(72, 96))
    built = _build(photos, tmp_path / "map", sd=sd)
    assert set(built.centroids) == {"sd"}
    assert built.centroids["sd"].reason == "uninitialised centroids"
    assert bool(Localizer.load(built.path).models["sd"].net.netvlad.initialised)


def test_a_too_small_map_or_a_pca_model_cannot_refit(frames, photos, tiny_sd, tmp_path, capsys):
    two = _write_photos(tmp_path / "two", frames[:2], [True, True])
    models = ["--ld", str(TINY), "--sd", str(tiny_sd), "--segmenter", str(SEGMENTER)]
    argv = ["map", "build", "--images", str(two), *models, "--out", str(tmp_path / "m")]
    one_line_error(
        capsys,
        [*argv, "--k", "1", "--fit-centroids"],
        "map too small to fit the LD NetVLAD centroids: 2 images give 60 local features",
        "at least 3 images",
    )
    argv = ["map", "build", "--images", str(photos), *MODELS, "--out", str(tmp_path / "m")]
    one_line_error(capsys, [*argv, "--fit-centroids", "--k", "3"], "sd: cannot refit", "PCA")
    assert not (tmp_path / "m").exists() and not (tmp_path / "m.partial").exists()


# --------------------------------------------------------------------------- errors
def test_an_image_without_position_or_a_large_k_is_one_line(frames, photos, tmp_path, capsys):
    untagged = _write_photos(tmp_path / "mixed", frames[:3], [False, True, True])
    argv = ["map", "build", *MODELS, "--out", str(tmp_path / "m")]
    one_line_error(capsys, [*argv, "--images", str(untagged)], "mixed/IMG_0000.jpg: no EXIF GPS")
    listed = _write_photos(tmp_path / "listed", frames[:3], [False] * 3)
    rows = [f"IMG_{i:04d}.jpg,{_position(i)[0]},{_position(i)[1]},listed,database" for i in (0, 2)]
    (listed / "positions.csv").write_text("\n".join(["path,lat,lon,traversal,role", *rows]))
    one_line_error(capsys, [*argv, "--images", str(listed)], "listed/IMG_0001.jpg: no position")
    one_line_error(capsys, [*argv, "--images", str(photos), "--k", "6"], "--k 6: at most 5")
    one_line_error(capsys, [*argv, "--images", str(photos), "--data", str(photos)], "not allowed")
