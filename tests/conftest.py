import os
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
