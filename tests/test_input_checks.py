"""Arguments, config ranges, images and files are checked before any work: one line
naming the field or file (exit 2), oversized images refused from their header, a file
that is not what its name says refused, and a closed stdout ending quietly."""

from __future__ import annotations

import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import warnings
import zlib
from pathlib import Path

import pytest
import torch
import yaml
from conftest import one_line_error

from semloc.cli import main
from semloc.data.images import MAX_PIXELS, load_rgb
from semloc.errors import SemlocInputError
from semloc.pipeline.config import load_config

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
PIPELINE = REPO / "configs" / "pipeline" / "synthtown.yaml"
LOCALIZER = "localizer-synthtown-small"
EXIT_CODES = {signal.SIGTERM: 143, signal.SIGINT: 130}


# ------------------------------------------------------------------ limits
@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (
            ["index", "search", "--index", "i", "--queries", "q", "--out", "o.json", "--k", "0"],
            "--k",
        ),
        (["index", "build", "--store", "s", "--out", "o", "--pca-dim", "0"], "--pca-dim"),
        (
            ["extract", "--ckpt", "c", "--data", "d", "--out", "o", "--batch-size", "0"],
            "--batch-size",
        ),
        (
            [
                "segment",
                "predict",
                "--ckpt",
                "c",
                "--data",
                "d",
                "--out",
                "o",
                "--batch-size",
                "-2",
            ],
            "--batch-size",
        ),
        (
            ["segment", "select", "--predicted", "p", "--out", "o", "--per-traversal", "0"],
            "--per-traversal",
        ),
        (
            ["segment", "adjust-horizon", "--source", "s", "--out", "o", "--target-horizon", "nan"],
            "--target-horizon",
        ),
        (["pca", "--ckpt", "c", "--out", "o", "--dim", "0"], "--dim"),
        (["data", "synthtown", "--out", "o", "--seed", "-1"], "--seed"),
        (["evaluate", "--data", "d", "--out", "o", "--seed", "-1"], "--seed"),
        (["data", "split", "d", "--gap", "-1"], "--gap"),
        (["localize", "--bundle", "b", "x.png", "--k", "0"], "--k"),
        (["export", "--localizer", "--out", "o", "--w", "1.5"], "--w"),
        (["export", "--localizer", "--out", "o", "--k", "0"], "--k"),
        (["zoo", "fetch", "card", "--timeout", "inf"], "--timeout"),
        (["index", "build", "--store", "s", "--out", "o", "--pca-dim", "many"], "--pca-dim"),
    ],
)
def test_numeric_options_out_of_range_are_parser_errors(
    capsys, monkeypatch, tmp_path, argv, option
):
    monkeypatch.chdir(tmp_path)  # the relative paths of ``argv``, were a command to run
    err = one_line_error(capsys, argv, f"argument {option}: expected")
    assert repr(argv[-1]) in err


@pytest.mark.parametrize("gap", ["nan", "inf", "-0.5"])
def test_data_split_refuses_a_bad_gap_and_keeps_the_manifest(synthtown_tiny, tmp_path, capsys, gap):
    data = tmp_path / "data"
    shutil.copytree(synthtown_tiny, data, ignore=shutil.ignore_patterns("source-city"))
    before = (data / "manifest.csv").read_bytes()
    one_line_error(capsys, ["data", "split", str(data), "--gap", gap], "--gap", repr(gap))
    assert (data / "manifest.csv").read_bytes() == before


def test_pca_dim_above_the_descriptor_dimension_is_refused_before_fitting(
    pr_checkpoint, tmp_path, capsys
):
    argv = ["pca", "--ckpt", str(pr_checkpoint), "--dim", "4096", "--out", str(tmp_path / "p")]
    one_line_error(capsys, argv, "--dim 4096", "2048-d")


# --------------------------------------------------------------- pixel cap
def _png_claiming(path: Path, width: int, height: int) -> Path:
    """A PNG whose header says ``width x height`` 1-bit pixels, with one compressed row:
    a few bytes on disk that would decode to width x height x 3 bytes as RGB."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    header = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)
    row = zlib.compress(b"\0" * (1 + (width + 7) // 8))
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", row) + chunk(b"IEND", b"")
    )
    return path


@pytest.mark.parametrize("side", [9_000, 20_000])  # below / above PIL's own bomb limits
def test_images_above_the_pixel_cap_are_refused_from_the_header(tmp_path, side):
    assert side * side > MAX_PIXELS
    path = _png_claiming(tmp_path / "big.png", side, side)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no DecompressionBombWarning either
        with pytest.raises(SemlocInputError, match=rf"{re.escape(str(path))}: image.* 64 Mpx"):
            load_rgb(path)


def test_localize_refuses_a_decompression_bomb_in_one_line(tmp_path, capsys):
    path = _png_claiming(tmp_path / "bomb.png", 20_000, 20_000)
    one_line_error(capsys, ["localize", "--bundle", LOCALIZER, str(path)], str(path), "64 Mpx")


# ------------------------------------------------------- pipeline config ranges
@pytest.mark.parametrize(
    ("section", "field", "value"),
    [
        ("evaluation", "k", -1),
        ("evaluation", "batch_size", 0),
        ("evaluation", "gallery_rows", -1),
        ("evaluation", "radius_m", 0.0),
        ("evaluation", "radius_m", float("inf")),
        ("data", "split_gap_m", float("nan")),
        ("data", "split_gap_m", -1.0),
        ("segmentation", "per_traversal", 0),
        ("keypoint", "max_keypoints", 0),
        ("keypoint", "ratio", 0.0),
        ("keypoint", "ratio", 1.5),
    ],
)
def test_pipeline_config_ranges_name_the_field(tmp_path, section, field, value):
    variant = tmp_path / "variant.yaml"
    variant.write_text(yaml.safe_dump({"base": str(PIPELINE), section: {field: value}}))
    with pytest.raises(SemlocInputError, match=f"{section}.{field}: expected"):
        load_config(variant)


def test_pipeline_with_a_bad_k_fails_before_the_first_stage(tmp_path, capsys):
    # a data folder that the first stage would refuse: a check after it would come too late
    data = {"synthtown": None, "path": str(tmp_path / "no-data")}
    variant = tmp_path / "variant.yaml"
    variant.write_text(
        yaml.safe_dump({"base": str(PIPELINE), "data": data, "evaluation": {"k": -1}})
    )
    out = tmp_path / "run"
    argv = ["pipeline", "--config", str(variant), "--out", str(out)]
    one_line_error(capsys, argv, "evaluation.k: expected an integer >= 1, got -1")
    assert not (out / "data").exists()


# --------------------------------------------------- fit configuration errors
FIT = REPO / "configs" / "netvlad" / "synthtown_rgb.yaml"


def _fit_error(capsys, monkeypatch, tmp_path, *arguments: str) -> str:
    """The last stderr line of a ``semloc fit`` of FIT + ``arguments`` that must be refused
    with exit code 2 before any training: the data folder does not exist, so a value that
    got through would fail later with a message naming no field."""
    monkeypatch.setattr(sys, "argv", sys.argv[:1])
    monkeypatch.chdir(tmp_path)  # the config's relative log folder lands here
    absent = ["--data.root", str(tmp_path / "absent"), "--data.generate=null"]
    assert main(["fit", "--config", str(FIT), *absent, *arguments]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert not any("usage:" in line or "Traceback" in line for line in lines), lines
    assert lines[-1].startswith("semloc: error:")
    return lines[-1]


@pytest.mark.parametrize(
    "argument, needle",
    [
        ("--trainer.max_epochz=3", "unrecognized arguments: --trainer.max_epochz=3"),
        ("--trainer.max_epochs=two", "trainer.max_epochs: expected int, got two"),
        ("--model.init_args.num_clusters=x", "model.init_args.num_clusters: expected int"),
        ("--trainer.max_epochs=-5", "trainer: `max_epochs` must be a non-negative integer"),
        ("--model.init_args.num_clusters=-1", "num_clusters: expected an integer in [1, 4096]"),
        ("--model.init_args.num_clusters=1000000000", "got 1000000000"),
        ("--model.init_args.margin=0", "model.init_args.margin: expected a finite number > 0"),
        ("--data.image_size=[0,0]", "data.image_size: expected a list of 2 values, each an"),
        ("--data.batch_size=0", "data.batch_size: expected an integer >= 1, got 0"),
        ("--data.num_workers=many", "data.num_workers"),
        ("--model.init_args.cache_dtype=int8", "model.init_args.cache_dtype"),
        ("--trainer.default_root_dir=/proc/semloc", "trainer.default_root_dir: /proc/semloc"),
    ],
)
def test_fit_argument_errors_are_one_line_naming_the_field(
    argument, needle, capsys, monkeypatch, tmp_path
):
    assert needle in _fit_error(capsys, monkeypatch, tmp_path, argument)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("trainer:\n  max_epoks: 2\n", "does not accept option 'trainer.max_epoks'"),
        ("trainer:\n  max_epochs: two\n", "trainer.max_epochs: expected int, got two"),
        ("trainer: [1,\n", "variant.yaml: cannot be read, not valid YAML"),
        ("trainer: !!python/object:os.system {}\n", "variant.yaml: cannot be read, not valid"),
    ],
)
def test_fit_config_file_errors_are_one_line(text, needle, capsys, monkeypatch, tmp_path):
    variant = tmp_path / "variant.yaml"
    variant.write_text(f"base: {FIT}\n{text}")
    assert needle in _fit_error(capsys, monkeypatch, tmp_path, "--config", str(variant))


def test_a_missing_fit_config_is_one_line(capsys, monkeypatch, tmp_path):
    missing = tmp_path / "missing.yaml"
    err = _fit_error(capsys, monkeypatch, tmp_path, "--config", str(missing))
    assert f"config: File does not exist: '{missing}'" in err


def test_fit_help_still_prints_the_whole_usage(capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", sys.argv[:1])
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "usage:" in out and "--trainer.max_epochs" in out


@pytest.mark.parametrize(
    "overrides, needles",
    [
        ({"trainer": {"max_epokhs": 1}}, ("netvlad.ld (", "max_epokhs")),
        ({"data": {"batch_size": "four"}}, ("netvlad.ld (", "data.batch_size: expected int")),
    ],
)
def test_a_bad_training_section_stops_the_pipeline_before_its_first_stage(
    overrides, needles, tmp_path, capsys
):
    raw = yaml.safe_load(PIPELINE.read_text())
    section = {**raw["netvlad"]["ld"], "overrides": overrides}
    section["config"] = str((PIPELINE.parent / section["config"]).resolve())
    variant = tmp_path / "variant.yaml"
    variant.write_text(yaml.safe_dump({"base": str(PIPELINE), "netvlad": {"ld": section}}))
    out = tmp_path / "run"
    one_line_error(capsys, ["pipeline", "--config", str(variant), "--out", str(out)], *needles)
    assert not (out / "data").exists()


# ------------------------------------------------------- files that are not what they say
@pytest.mark.parametrize(
    "text, needle",
    [
        ("{bad json", "positives.json: not a readable JSON explicit ground truth"),
        ('{"overcast/rgb/000000.png": 3}', "expected a list of database paths, got 3"),
    ],
)
def test_a_corrupt_positives_file_is_one_line(synthtown_tiny, tmp_path, capsys, text, needle):
    folder = tmp_path / "copy"
    shutil.copytree(synthtown_tiny, folder)
    (folder / "positives.json").write_text(text)
    one_line_error(capsys, ["data", "info", str(folder)], needle)


@pytest.mark.parametrize("content", [b"not a checkpoint\n", b"hello world\n", b"pickle"])
def test_pca_export_and_extract_refuse_a_file_that_is_no_checkpoint(
    synthtown_tiny, tmp_path, capsys, content
):
    fake = tmp_path / "model.ckpt"
    if content == b"pickle":
        torch.save({"anything": object}, fake)  # a class: unpickling it would run code
    else:
        fake.write_bytes(content)
    for argv in (
        ["pca", "--ckpt", str(fake), "--data", str(synthtown_tiny), "--dim", "8"],
        ["export", "--ckpt", str(fake)],
        ["extract", "--ckpt", str(fake), "--data", str(synthtown_tiny)],
    ):
        one_line_error(capsys, [*argv, "--out", str(tmp_path / "out")], str(fake), "checkpoint")
    assert not (tmp_path / "out").exists()


# -------------------------------------------------------------------- the standard streams
def test_a_reader_that_closes_stdout_ends_the_command_quietly(synthtown_tiny):
    read, write = os.pipe()
    os.close(read)  # as `| head -1` has, once it has read its line
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    argv = [sys.executable, "-m", "semloc", "data", "info", str(synthtown_tiny), "--json"]
    try:
        done = subprocess.run(argv, stdout=write, stderr=subprocess.PIPE, cwd=REPO, env=env)
    finally:
        os.close(write)
    assert done.returncode == 128 + signal.SIGPIPE
    assert done.stderr == b""


# ---------------------------------------------------------------- evaluate's options
def test_evaluate_refuses_a_w_without_a_hybrid(synthtown_tiny, tmp_path, capsys):
    out = tmp_path / "r"
    argv = ["evaluate", "--data", str(synthtown_tiny), "--methods", "thumbnail", "--w", "0.3"]
    one_line_error(capsys, [*argv, "--out", str(out)], "--w 0.3", "--hybrid")
    assert not out.exists()
