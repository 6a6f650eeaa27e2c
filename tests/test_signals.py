"""SIGTERM and SIGINT stop a fit resumably (a `last.ckpt`, exit 143 / 130), and a pipeline
never records a stage they stopped: a rerun resumes it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import lightning as L
import pytest
import torch
import yaml

from semloc.cli import main

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
PIPELINE = REPO / "configs" / "pipeline" / "synthtown.yaml"
LOCALIZER = "localizer-synthtown-small"
EXIT_CODES = {signal.SIGTERM: 143, signal.SIGINT: 130}


class StepMarker(L.Callback):
    """Test helper, imported by the fits below (``test_signals.StepMarker``): appends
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
                {"class_path": "test_signals.StepMarker", "init_args": {"path": str(steps)}},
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
    """Fits in this process find ``test_signals.StepMarker`` (whatever pytest's import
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
