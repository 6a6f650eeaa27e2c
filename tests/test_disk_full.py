"""A full disk is one line naming the path and the free space, and leaves the old output
(or nothing) behind: stores are allocated before any row is written."""

from __future__ import annotations

import errno
import io
import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest
from conftest import one_line_error, store_meta, unit_store
from PIL import Image

from semloc.cli import main
from semloc.data.descriptor_store import DescriptorStoreWriter
from semloc.errors import SemlocInputError
from semloc.io import write_json_atomic
from semloc.retrieval import index as index_module
from semloc.retrieval.index import INDEX_FILE

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
PIPELINE = REPO / "configs" / "pipeline" / "synthtown.yaml"
LOCALIZER = "localizer-synthtown-small"
EXIT_CODES = {signal.SIGTERM: 143, signal.SIGINT: 130}


# ------------------------------------------------------------------ disk full
def _disk_full(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_store_array_is_allocated_on_disk_before_any_row_is_mapped(tmp_path):
    # a sparse memory map meets a full disk as SIGBUS: the blocks must be there up front
    path, meta = tmp_path / "db", store_meta(500)
    with DescriptorStoreWriter(path, 500, 64, meta) as writer:
        assert writer.tmp_path.stat().st_blocks * 512 >= 500 * 64 * 4
        writer.write(np.ones((500, 64), np.float32))


def test_a_store_larger_than_the_free_space_is_one_line_and_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(os, "posix_fallocate", _disk_full)
    with pytest.raises(SemlocInputError, match=r"db\.npy: no space left on device \(needs 0\.1 MB"):
        unit_store(tmp_path / "db", rows=500, dim=64)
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
    store, index = unit_store(tmp_path / "db"), tmp_path / "index"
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
    one_line_error(capsys, argv, f"{out}: no space left on device (", "MB free in")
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
