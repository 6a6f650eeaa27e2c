"""Reliability under adversarial use: signals stop training resumably and are never recorded
as a finished stage, outputs replace only what semloc wrote, argument and config ranges
are checked before any work, and oversized images are refused from their header."""

from __future__ import annotations

import errno
import io
import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
import warnings
import zlib
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
import yaml
from conftest import one_line_error
from PIL import Image

from semloc.cli import main
from semloc.data.descriptor_store import DescriptorStore, DescriptorStoreWriter
from semloc.data.images import MAX_PIXELS, load_rgb
from semloc.errors import SemlocInputError
from semloc.io import guard_output, write_json_atomic
from semloc.pipeline.config import load_config
from semloc.retrieval import index as index_module
from semloc.retrieval.index import INDEX_FILE, SIDECAR_FILE, build_index

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
PIPELINE = REPO / "configs" / "pipeline" / "synthtown.yaml"
LOCALIZER = "localizer-synthtown-small"
EXIT_CODES = {signal.SIGTERM: 143, signal.SIGINT: 130}


class StepMarker(L.Callback):
    """Test helper, imported by the fits below (``test_reliability.StepMarker``): appends
    the global step to ``path`` after every training batch and sleeps ``delay`` seconds,
    so that a test knows training has begun and signals it mid-epoch."""

    def __init__(self, path: str, delay: float = 0.1) -> None:
        self.path, self.delay = Path(path), delay

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        with self.path.open("a") as f:
            f.write(f"{trainer.global_step}\n")
        time.sleep(self.delay)


def _steps(path: Path) -> list[int]:
    return [int(s) for s in path.read_text().split()] if path.is_file() else []


# ------------------------------------------------------------------- signals
def _fit_config(folder: Path, data: Path, steps: Path) -> Path:
    """A small segmentation fit on SynthTown tiny's source city (6 batches of 2 per epoch,
    random init, 64 x 80 images) whose StepMarker logs every step into ``steps``."""
    config = {
        "base": str(REPO / "configs" / "segmentation" / "synthtown_source.yaml"),
        "trainer": {
            "max_epochs": 20,
            "limit_val_batches": 1,
            "enable_progress_bar": False,
            "enable_model_summary": False,
            "default_root_dir": str(folder),
            "logger": {"init_args": {"save_dir": str(folder), "name": "fit", "version": 0}},
            "callbacks": [
                {
                    "class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
                    "init_args": {"filename": "last", "enable_version_counter": False},
                },
                {"class_path": "test_reliability.StepMarker", "init_args": {"path": str(steps)}},
            ],
        },
        "model": {
            "init_args": {
                "encoder_weights": None,
                "encoder_depth": 4,
                "decoder_channels": 32,
                "log_images": 0,
            }
        },
        "data": {
            "root": str(data / "source-city"),
            "image_size": [64, 80],
            "batch_size": 2,
            "eval_batch_size": 4,
        },
    }
    path = folder / "fit.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def _signalled(argv: list[str], steps: Path, signum: signal.Signals) -> tuple[int, str]:
    """Run ``python -m semloc ARGV`` until its first training step, then send ``signum``;
    its exit code and stderr."""
    paths = [str(TESTS), *filter(None, [os.environ.get("PYTHONPATH")])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(paths), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "semloc", *argv],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not _steps(steps):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"no training step: {proc.communicate()[1][-2000:]}")
        time.sleep(0.05)
    proc.send_signal(signum)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail(f"{signum.name} did not stop: {proc.communicate()[1][-2000:]}")
    return proc.returncode, err


@pytest.fixture
def in_process_fit(monkeypatch):
    """Fits in this process find ``test_reliability.StepMarker`` (whatever pytest's import
    mode) and use one torch thread, as the subprocesses do: on 2 cores shared with another
    busy process, two OpenMP threads make a step of these fits 4 s instead of 0.1 s."""
    monkeypatch.syspath_prepend(str(TESTS))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_stops_fit_with_a_resumable_last_ckpt(
    signum, synthtown_tiny, tmp_path, in_process_fit
):
    steps = tmp_path / "steps.txt"
    config = _fit_config(tmp_path, synthtown_tiny, steps)
    code, err = _signalled(["fit", "--config", str(config)], steps, signum)
    last = tmp_path / "fit" / "version_0" / "checkpoints" / "last.ckpt"
    assert code == EXIT_CODES[signum], err
    assert err.strip().splitlines()[-1] == (
        f"semloc: stopped by {signum.name} (saved {last} to resume from)"
    )
    saved = torch.load(last, map_location="cpu", weights_only=False)
    done = _steps(steps)
    assert saved["global_step"] == done[-1] < 6 and saved["epoch"] == 0  # mid-epoch
    assert saved["optimizer_states"]  # resumable, not weights only

    steps.unlink()
    resume = ["fit", "--config", str(config), "--trainer.max_epochs=1", f"--ckpt_path={last}"]
    assert main(resume) == 0
    assert _steps(steps) == list(range(done[-1] + 1, 7))  # the rest of epoch 0


def _pipeline_config(folder: Path, data: Path, steps: Path) -> Path:
    """The SynthTown pipeline on the tiny fixture whose teacher is :func:`_fit_config`'s."""
    teacher = _fit_config(folder, data, steps)
    variant = {
        "base": str(PIPELINE),
        "data": {"synthtown": None, "path": str(data)},
        "segmentation": {"teacher": {"config": str(teacher), "overrides": {}}},
    }
    path = folder / "pipeline.yaml"
    path.write_text(yaml.safe_dump(variant))
    return path


def _signal_self_after_step(steps: Path, signum: signal.Signals) -> threading.Thread:
    """A thread that sends ``signum`` to this process once ``steps`` has a line."""

    def wait_and_signal() -> None:
        deadline = time.monotonic() + 120
        while not _steps(steps) and time.monotonic() < deadline:
            time.sleep(0.05)
        os.kill(os.getpid(), signum)

    thread = threading.Thread(target=wait_and_signal, daemon=True)
    thread.start()
    return thread


@pytest.mark.slow
def test_pipeline_never_records_an_interrupted_stage_and_a_rerun_resumes_it(
    synthtown_tiny, tmp_path, in_process_fit, capsys
):
    steps, out = tmp_path / "steps.txt", tmp_path / "run"
    config = _pipeline_config(tmp_path, synthtown_tiny, steps)
    argv = ["pipeline", "--config", str(config), "--out", str(out)]
    code, err = _signalled(argv, steps, signal.SIGTERM)
    assert code == 143, err
    assert "stage teacher: interrupted, not recorded; rerun to resume" in err
    assert (out / "split" / "stage.json").is_file()
    assert not (out / "teacher" / "stage.json").exists()
    assert (out / "teacher" / "pending.json").is_file()
    last = out / "teacher" / "tb" / "version_0" / "checkpoints" / "last.ckpt"
    first = _steps(steps)
    assert torch.load(last, map_location="cpu", weights_only=False)["global_step"] == first[-1]

    # the rerun resumes the stage from last.ckpt (a real SIGINT to this process stops it)
    steps.unlink()
    sender = _signal_self_after_step(steps, signal.SIGINT)
    assert main(argv) == 130
    sender.join()
    err = capsys.readouterr().err
    assert "stage teacher (resuming)" in err and "stopped by SIGINT" in err
    assert _steps(steps)[0] == first[-1] + 1
    assert not (out / "teacher" / "stage.json").exists()


# -------------------------------------------------------------- output guard
def _store_meta(rows: int) -> dict:
    return {
        "model_id": "netvlad-test",
        "model_hash": "h1",
        "modality": "rgb",
        "traversal": "day",
        "paths": [f"day/{i:06d}.png" for i in range(rows)],
        "normalisation": "l2",
    }


def _store(path: Path, rows: int = 12, dim: int = 8) -> DescriptorStore:
    meta = _store_meta(rows)
    vectors = np.random.default_rng(0).standard_normal((rows, dim)).astype(np.float32)
    with DescriptorStoreWriter(path, rows, dim, meta) as writer:
        writer.write(vectors / np.linalg.norm(vectors, axis=1, keepdims=True))
    return DescriptorStore.open(path)


def test_guard_output_allows_only_semloc_outputs(tmp_path):
    assert guard_output(tmp_path / "new", "index.json", "an index folder") == tmp_path / "new"
    (tmp_path / "empty").mkdir()
    guard_output(tmp_path / "empty", "index.json", "an index folder")
    (tmp_path / "ours").mkdir()
    (tmp_path / "ours" / "index.json").write_text("{}")
    guard_output(tmp_path / "ours", "index.json", "an index folder")
    (tmp_path / "a-file").write_text("keep me")
    (tmp_path / "dataset").mkdir()
    (tmp_path / "dataset" / "manifest.csv").write_text("path\n")
    for foreign in ("a-file", "dataset"):
        with pytest.raises(SemlocInputError, match=f"{foreign}: exists and is not an index"):
            guard_output(tmp_path / foreign, "index.json", "an index folder")


def test_index_build_replaces_only_an_index_folder(tmp_path, capsys):
    store = _store(tmp_path / "db")
    build = ["index", "build", "--store", str(store.path)]
    a_file, dataset = tmp_path / "notes.txt", tmp_path / "dataset"
    a_file.write_text("keep me")
    dataset.mkdir()
    (dataset / "manifest.csv").write_text("path,traversal\n")
    for target in (a_file, dataset):
        one_line_error(capsys, [*build, "--out", str(target)], str(target), "not an index folder")
    assert a_file.read_text() == "keep me" and (dataset / "manifest.csv").is_file()
    index = tmp_path / "index"
    assert main([*build, "--out", str(index)]) == 0
    assert main([*build, "--out", str(index)]) == 0  # its own output: replaced
    assert (index / SIDECAR_FILE).is_file()


def test_file_outputs_refuse_folders_and_unknown_suffixes(tmp_path, capsys):
    store = _store(tmp_path / "db")
    build_index(store).save(tmp_path / "index")
    search = ["index", "search", "--index", str(tmp_path / "index"), "--queries", str(store.path)]
    one_line_error(capsys, [*search, "--out", str(tmp_path)], str(tmp_path), "is a folder")
    one_line_error(capsys, [*search, "--out", str(tmp_path / "hits.txt")], "hits.txt", ".json")
    localize = ["localize", "--bundle", LOCALIZER, str(tmp_path / "query.png")]
    one_line_error(capsys, [*localize, "--viz", str(tmp_path)], str(tmp_path), "is a folder")
    one_line_error(capsys, [*localize, "--viz", str(tmp_path / "out.xyz")], "out.xyz", ".png")


def test_concurrent_index_saves_all_succeed_and_leave_one_folder(tmp_path):
    index = build_index(_store(tmp_path / "db"))
    errors: list[Exception] = []

    def save_repeatedly(target: Path, start: threading.Barrier) -> None:
        start.wait()
        try:
            for _ in range(10):
                index.save(target)
        except Exception as exc:  # noqa: BLE001 - any failure is the finding
            errors.append(exc)

    for attempt in range(10):  # the race needs a few tries to show
        target, start = tmp_path / f"maps-{attempt}" / "idx", threading.Barrier(3)
        threads = [threading.Thread(target=save_repeatedly, args=(target, start)) for _ in range(3)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert errors == []
        assert [p.name for p in target.parent.iterdir()] == ["idx"]  # no .idx.old.* / .tmp
        assert len(type(index).load(target)) == len(index)


# ------------------------------------------------------------------ limits
@pytest.fixture(scope="module")
def pr_checkpoint(tmp_path_factory, save_untrained_checkpoint) -> Path:
    """An untrained PlaceRecognitionModule (AlexNet, 8 clusters: 2048-d) checkpoint."""
    path = tmp_path_factory.mktemp("ckpt") / "best.ckpt"
    save_untrained_checkpoint(path, {"root": "elsewhere", "modality": "rgb"})
    return path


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


# ------------------------------------------------------------------ disk full
def _disk_full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_store_array_is_allocated_on_disk_before_any_row_is_mapped(tmp_path):
    # a sparse memory map meets a full disk as SIGBUS: the blocks must be there up front
    path, meta = tmp_path / "db", _store_meta(500)
    with DescriptorStoreWriter(path, 500, 64, meta) as writer:
        assert writer.tmp_path.stat().st_blocks * 512 >= 500 * 64 * 4
        writer.write(np.ones((500, 64), np.float32))


def test_a_store_larger_than_the_free_space_is_one_line_and_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(os, "posix_fallocate", _disk_full)
    with pytest.raises(SemlocInputError, match=r"db\.npy: no space left on device \(needs 0\.1 MB"):
        _store(tmp_path / "db", rows=500, dim=64)
    assert list(tmp_path.iterdir()) == []


def test_a_full_disk_while_writing_keeps_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "report.json"
    write_json_atomic(target, {"old": True})
    monkeypatch.setattr(Path, "write_bytes", _disk_full)
    with pytest.raises(SemlocInputError, match=r"report\.json: no space left on device \(.* free"):
        write_json_atomic(target, {"new": True})
    assert json.loads(target.read_text()) == {"old": True}
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


def test_index_build_on_a_full_disk_is_one_line_and_keeps_the_old_index(
    tmp_path, capsys, monkeypatch
):
    store, index = _store(tmp_path / "db"), tmp_path / "index"
    build = ["index", "build", "--store", str(store.path), "--out", str(index)]
    assert main(build) == 0
    before = {p.name: p.read_bytes() for p in index.iterdir()}

    class FullDiskFile(io.BytesIO):
        write = _disk_full

    def index_file_does_not_fit(path, *args, **kwargs):
        # the index is streamed to an open file by faiss, whose callback's OSError must surface
        if Path(path).name == INDEX_FILE:
            return FullDiskFile()
        return open(path, *args, **kwargs)

    monkeypatch.setattr(index_module, "open", index_file_does_not_fit, raising=False)
    one_line_error(capsys, build, f"{index}: no space left on device (")
    assert {p.name: p.read_bytes() for p in index.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["db.json", "db.npy", "index"]


def test_an_export_on_a_full_disk_is_one_line_and_leaves_nothing(
    pr_checkpoint, tmp_path, capsys, monkeypatch
):
    import safetensors.torch

    def disk_full(*args, **kwargs):  # what its Rust writer raised on a full tmpfs here
        raise safetensors.SafetensorError(
            "Error while serializing: I/O error: No space left on device (os error 28)"
        )

    monkeypatch.setattr(safetensors.torch, "save_file", disk_full)
    out = tmp_path / "bundle"
    argv = ["export", "--ckpt", str(pr_checkpoint), "--out", str(out)]
    _one_line_error(capsys, argv, f"{out}: no space left on device (", "MB free in")
    assert list(tmp_path.iterdir()) == []


def test_synthtown_generation_on_a_full_disk_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(Image.Image, "save", _disk_full)
    out = tmp_path / "st"
    argv = ["data", "synthtown", "--preset", "tiny", "--out", str(out)]
    one_line_error(capsys, argv, ".png: no space left on device")


def test_an_output_folder_on_a_full_disk_is_named_with_its_free_space(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.setattr(Path, "write_bytes", _disk_full)  # the folder's write probe
    out = tmp_path / "st"
    argv = ["data", "synthtown", "--preset", "tiny", "--out", str(out)]
    one_line_error(capsys, argv, f"{out}: no space left on device (", "MB free in")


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


# ------------------------------------------------- output folders semloc did not create
def _listing(folder: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in sorted(folder.iterdir())}


def test_evaluate_refuses_a_users_folder_and_reruns_into_its_own(synthtown_tiny, tmp_path, capsys):
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "report.md").write_text("my own report\n")
    argv = ["evaluate", "--data", str(synthtown_tiny), "--methods", "thumbnail"]
    _one_line_error(capsys, [*argv, "--out", str(mine)], str(mine), "not an evaluation report")
    assert _listing(mine) == {"report.md": "my own report\n"}
    out = tmp_path / "report"
    assert main([*argv, "--out", str(out)]) == 0
    (out / "report.md").unlink()
    assert main([*argv, "--out", str(out)]) == 0  # its own earlier output: written again
    assert "thumbnail" in (out / "report.md").read_text()


@pytest.mark.parametrize("command", ["extract", "extract --merge", "pipeline"])
def test_folder_outputs_refuse_a_users_folder(
    command, pr_checkpoint, synthtown_tiny, tmp_path, capsys
):
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "report.md").write_text("my own report\n")
    argv = {
        "extract": ["extract", "--ckpt", str(pr_checkpoint), "--data", str(synthtown_tiny)],
        "extract --merge": ["extract", "--merge", str(tmp_path / "shards")],
        "pipeline": ["pipeline", "--config", str(PIPELINE), "--quick"],
    }[command]
    _one_line_error(capsys, [*argv, "--out", str(mine)], str(mine), "choose a new or empty")
    assert _listing(mine) == {"report.md": "my own report\n"}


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
    _one_line_error(capsys, [*argv, "--out", str(out)], "--w 0.3", "--hybrid")
    assert not out.exists()
