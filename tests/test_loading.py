"""``num_workers: auto``: DataLoader workers chosen by the usable cores."""

import os

import pytest

from semloc.cli import main
from semloc.data.datamodule import GeoDataModule
from semloc.data.loading import loader_options, resolve_workers, usable_cores
from semloc.errors import SemlocInputError


@pytest.mark.parametrize(("cores", "workers"), [(1, 0), (2, 0), (3, 1), (8, 4), (64, 4)])
def test_auto_gives_no_worker_up_to_two_cores_and_half_the_cores_above(monkeypatch, cores, workers):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(cores)))
    assert usable_cores() == cores
    assert resolve_workers("auto") == workers
    options = loader_options("auto")
    assert options["num_workers"] == workers and options["persistent_workers"] == (workers > 0)


def test_a_given_number_of_workers_is_kept():
    assert resolve_workers(3) == 3 and loader_options(0)["persistent_workers"] is False


def test_bad_worker_settings_are_one_line_errors(tmp_path, capsys):
    with pytest.raises(SemlocInputError, match="num_workers"):
        GeoDataModule(str(tmp_path), num_workers="many")  # type: ignore[arg-type]
    argv = ["extract", "--ckpt", "x.ckpt", "--data", "d", "--out", str(tmp_path / "o")]
    assert main([*argv, "--num-workers", "-1"]) == 2
    assert "expected auto or an integer >= 0, got '-1'" in capsys.readouterr().err
