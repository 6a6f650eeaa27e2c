"""What a user sees: semloc's own lines by default, third-party output with --verbose."""

import logging
import warnings

import pytest
from tiny_fits import tiny_netvlad_arguments

from semloc import verbosity
from semloc.cli import main

CHATTER = ("GPU available", "Tip:", "Total FLOPs", "in eval mode", "please provide at least")


def _fit(data, runs, *extra: str) -> None:
    argv = ["fit", "--config", "configs/netvlad/synthtown_rgb.yaml"]
    argv += tiny_netvlad_arguments(data, runs)
    argv += ["--trainer.max_epochs=1", "--trainer.limit_train_batches=2", *extra]
    assert main(argv) == 0


@pytest.mark.slow
def test_a_fit_prints_semlocs_lines_only_unless_verbose(synthtown_tiny, tmp_path, capfd):
    lightning_log = logging.getLogger("lightning.pytorch")
    with warnings.catch_warnings():  # the filters set here stay inside this test
        _fit(synthtown_tiny, tmp_path / "quiet")
        quiet = "".join(capfd.readouterr())
        assert "training queries:" in quiet  # semloc's own line
        assert not [line for line in quiet.splitlines() if any(c in line for c in CHATTER)]
        assert lightning_log.level == logging.WARNING
        _fit(synthtown_tiny, tmp_path / "verbose", "--verbose")
        loud = "".join(capfd.readouterr())
        # the model summary is printed; Lightning's info lines are logged at INFO again
        # (to stderr, or to pytest's log capture when pytest's handlers came first)
        assert "Total FLOPs" in loud and lightning_log.level == logging.INFO
    verbosity.set_verbose(False)


def test_semloc_log_debug_is_verbose(monkeypatch):
    monkeypatch.setenv(verbosity.ENV, "debug")
    verbosity.set_verbose(False)
    assert verbosity.is_verbose()
    monkeypatch.delenv(verbosity.ENV)
    verbosity.set_verbose(False)
    assert not verbosity.is_verbose()
    assert logging.getLogger("lightning.pytorch").level == logging.WARNING
