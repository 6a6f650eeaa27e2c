import os
from collections.abc import Iterator
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

REPO = Path(__file__).resolve().parents[1]


def one_line_error(capsys, argv, *needles) -> str:
    """Run ``semloc argv``; assert the documented bad-input outcome: exit code 2 and one
    line on stderr, ``semloc: error: ...``, no traceback, holding every needle. Returns
    the line. (Imported by the test files: ``from conftest import one_line_error``.)"""
    from semloc.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("semloc: error:") and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err
    return err


@pytest.fixture(scope="session", autouse=True)
def semloc_home(tmp_path_factory) -> Iterator[Path]:
    """``$SEMLOC_HOME`` of the session, for every test and the commands they start: the
    inference plans measured on this machine (and any zoo bundle) go there, never into
    the user's own cache. The tests run the plain inference path
    (``SEMLOC_INFERENCE_PLAN=plain``): every candidate gives its numbers up to rounding
    (tests/test_netvlad.py), and the calibration, tested in tests/test_inference_plan.py,
    would otherwise be paid again by every model and input size of a fresh session."""
    home = tmp_path_factory.mktemp("semloc-home")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SEMLOC_HOME", str(home))
        patch.setenv("SEMLOC_INFERENCE_PLAN", "plain")
        yield home


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Real data sets of ../shared/data (or $SEMLOC_SHARED_DATA); skip when absent."""
    root = Path(os.environ.get("SEMLOC_SHARED_DATA", REPO.parent / "shared" / "data"))
    if not root.is_dir():
        pytest.skip(f"shared data folder {root} not present")
    return root


@pytest.fixture(scope="session")
def synthtown_tiny(tmp_path_factory) -> Path:
    """SynthTown `tiny` (seed 0), generated once per test session: treat it as read-only."""
    from semloc.data.synthtown import generate

    out = tmp_path_factory.mktemp("synthtown-tiny")
    generate("tiny", out, seed=0, progress=False)
    return out


@pytest.fixture(scope="session")
def save_untrained_checkpoint():
    """``save(path, datamodule_hparams) -> module``: an untrained PlaceRecognitionModule
    (AlexNet, 8 NetVLAD clusters: 2048-d) saved at ``path`` laid out as Lightning saves
    one, without running a Trainer."""
    return _save_untrained_checkpoint


@pytest.fixture(scope="session")
def pr_checkpoint(tmp_path_factory, save_untrained_checkpoint) -> Path:
    """An untrained PlaceRecognitionModule (AlexNet, 8 clusters: 2048-d) checkpoint, shared
    by the session: read-only."""
    path = tmp_path_factory.mktemp("ckpt") / "best.ckpt"
    save_untrained_checkpoint(path, {"root": "elsewhere", "modality": "rgb"})
    return path


def _save_untrained_checkpoint(path: Path, datamodule: dict):
    import lightning
    import torch

    from semloc.tasks.place_recognition import PlaceRecognitionModule

    module = PlaceRecognitionModule(
        backbone="alexnet", pretrained=None, num_clusters=8, allow_uninitialised=True
    )
    state = {
        "state_dict": module.state_dict(),
        "hyper_parameters": dict(module.hparams),
        "datamodule_hyper_parameters": datamodule,
        "pytorch-lightning_version": lightning.__version__,
    }
    torch.save(state, path)
    return module


def store_meta(rows: int) -> dict:
    """The sidecar fields of a test store of ``rows`` day images."""
    return {
        "model_id": "netvlad-test",
        "model_hash": "h1",
        "modality": "rgb",
        "traversal": "day",
        "paths": [f"day/{i:06d}.png" for i in range(rows)],
        "normalisation": "l2",
    }


def unit_store(path: Path, rows: int = 12, dim: int = 8):
    """A store of ``rows`` random unit vectors of ``dim`` dimensions at ``path``, opened."""
    import numpy as np

    from semloc.data.descriptor_store import DescriptorStore, DescriptorStoreWriter

    meta = store_meta(rows)
    vectors = np.random.default_rng(0).standard_normal((rows, dim)).astype(np.float32)
    with DescriptorStoreWriter(path, rows, dim, meta) as writer:
        writer.write(vectors / np.linalg.norm(vectors, axis=1, keepdims=True))
    return DescriptorStore.open(path)
