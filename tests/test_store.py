"""Descriptor stores (streamed, atomic, resumable, validated) and extraction into them."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from semloc.cli import main
from semloc.data.datasets import GeoImageDataset, build_transform
from semloc.data.descriptor_store import DescriptorStore, DescriptorStoreWriter, store_files
from semloc.data.readers import read_dataset
from semloc.errors import SemlocInputError
from semloc.models import PlaceRecognitionNet
from semloc.tasks.extract import extract_store
from semloc.tasks.place_recognition import PlaceRecognitionModule

N, DIM = 10, 4


def _meta(n: int = N, model_hash: str = "abc") -> dict:
    return {
        "model_id": "test",
        "model_hash": model_hash,
        "modality": "rgb",
        "traversal": "night",
        "paths": [f"night/{i:06d}.png" for i in range(n)],
        "normalisation": "l2",
    }


def _rows(n: int = N, dim: int = DIM) -> np.ndarray:
    return np.random.default_rng(0).standard_normal((n, dim)).astype(np.float32)


def _write(path: Path, rows: np.ndarray, chunk: int = 3, resume: bool = False) -> None:
    with DescriptorStoreWriter(path, len(rows), rows.shape[1], _meta(len(rows)), resume) as w:
        for start in range(w.rows_done, len(rows), chunk):
            w.write(rows[start : start + chunk])


class Interrupt(Exception):
    pass


def _interrupted_write(path: Path, rows: np.ndarray, stop_after: int, resume: bool) -> None:
    with (
        pytest.raises(Interrupt),
        DescriptorStoreWriter(path, len(rows), rows.shape[1], _meta(len(rows)), resume) as w,
    ):
        w.write(rows[:stop_after])
        raise Interrupt


def test_round_trip(tmp_path):
    rows = _rows()
    _write(tmp_path / "night", rows)
    store = DescriptorStore.open(tmp_path / "night.npy", verify=True)
    np.testing.assert_array_equal(store.vectors, rows)
    assert len(store) == N and store.dim == DIM and store.paths == _meta()["paths"]
    assert store.meta["count"] == N and store.meta["created_with"]
    assert not store.vectors.flags.writeable
    assert sorted(p.name for p in tmp_path.iterdir()) == ["night.json", "night.npy"]


@pytest.mark.parametrize("resume", [False, True])
def test_interrupted_write_leaves_no_store(tmp_path, resume):
    _interrupted_write(tmp_path / "night", _rows(), 4, resume)
    npy, sidecar = store_files(tmp_path / "night")
    assert not npy.exists() and not sidecar.exists()
    with pytest.raises(SemlocInputError, match="sidecar not found"):
        DescriptorStore.open(npy)


def test_incomplete_write_is_refused(tmp_path):
    with (
        pytest.raises(SemlocInputError, match="only 3 of 10 rows"),
        DescriptorStoreWriter(tmp_path / "night", N, DIM, _meta()) as w,
    ):
        w.write(_rows()[:3])
    assert list(tmp_path.iterdir()) == []


def test_resume_continues_and_equals_uninterrupted_write(tmp_path):
    rows = _rows()
    _write(tmp_path / "ref", rows)
    _interrupted_write(tmp_path / "night", rows, 6, resume=True)
    with DescriptorStoreWriter(tmp_path / "night", N, DIM, _meta(), resume=True) as w:
        assert w.rows_done == 6
        w.write(rows[6:])
    resumed = DescriptorStore.open(tmp_path / "night")
    np.testing.assert_array_equal(resumed.vectors, DescriptorStore.open(tmp_path / "ref").vectors)
    assert resumed.meta == DescriptorStore.open(tmp_path / "ref").meta | {"traversal": "night"}
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "night.json",
        "night.npy",
        "ref.json",
        "ref.npy",
    ]


def test_progress_is_recorded_at_intervals_and_when_the_block_raises(tmp_path):
    rows, target = _rows(), tmp_path / "night"
    progress = target.with_name("night.npy.progress")
    with (
        pytest.raises(KeyboardInterrupt),
        DescriptorStoreWriter(target, N, DIM, _meta(), True, progress_every_s=3600) as w,
    ):
        w.write(rows[:2])
        w.write(rows[2:5])
        assert not progress.exists()  # not yet: the interval has not passed
        raise KeyboardInterrupt
    assert json.loads(progress.read_text())["rows_done"] == 5
    with DescriptorStoreWriter(target, N, DIM, _meta(), True, progress_every_s=0) as w:
        assert w.rows_done == 5
        w.write(rows[5:7])
        assert json.loads(progress.read_text())["rows_done"] == 7  # every write
        w.write(rows[7:])
    np.testing.assert_array_equal(DescriptorStore.open(target).vectors, rows)


def test_resume_with_other_metadata_starts_over(tmp_path):
    _interrupted_write(tmp_path / "night", _rows(), 6, resume=True)
    other = _meta(model_hash="another model")
    with DescriptorStoreWriter(tmp_path / "night", N, DIM, other, resume=True) as w:
        assert w.rows_done == 0
        w.write(_rows())
    assert DescriptorStore.open(tmp_path / "night").meta["model_hash"] == "another model"


def test_writer_rejects_bad_rows(tmp_path):
    with DescriptorStoreWriter(tmp_path / "night", N, DIM, _meta()) as w:
        with pytest.raises(SemlocInputError, match="shape"):
            w.write(np.zeros((2, DIM + 1)))
        bad = _rows()
        bad[2, 1] = np.nan
        with pytest.raises(SemlocInputError, match="row 2"):
            w.write(bad)
        w.write(_rows())
    with pytest.raises(SemlocInputError, match="3 paths for 10 rows"):
        DescriptorStoreWriter(tmp_path / "x", N, DIM, _meta(3))


def _corrupt_dim(npy: Path, sidecar: Path) -> None:
    sidecar.write_text(sidecar.read_text().replace(f'"dim": {DIM}', f'"dim": {DIM + 1}'))


def _truncate(npy: Path, sidecar: Path) -> None:
    npy.write_bytes(npy.read_bytes()[:-20])


def _drop_sidecar(npy: Path, sidecar: Path) -> None:
    sidecar.unlink()


def _drop_array(npy: Path, sidecar: Path) -> None:
    npy.unlink()


def _float64(npy: Path, sidecar: Path) -> None:
    np.save(npy, _rows().astype(np.float64))


@pytest.mark.parametrize(
    ("corrupt", "bad_file", "message"),
    [
        (_corrupt_dim, "npy", "dim 5"),
        (_truncate, "npy", "truncated"),
        (_drop_sidecar, "json", "sidecar not found"),
        (_drop_array, "npy", "array not found"),
        (_float64, "npy", "float32"),
    ],
)
def test_open_rejects_broken_stores(tmp_path, corrupt, bad_file, message):
    _write(tmp_path / "night", _rows())
    npy, sidecar = store_files(tmp_path / "night")
    corrupt(npy, sidecar)
    with pytest.raises(SemlocInputError, match=message) as err:
        DescriptorStore.open(tmp_path / "night")
    assert str(npy if bad_file == "npy" else sidecar) in str(err.value)


def test_verify_finds_nan_rows(tmp_path):
    _write(tmp_path / "night", _rows())
    npy, _ = store_files(tmp_path / "night")
    data = np.load(npy, mmap_mode="r+")
    data[7, 0] = np.nan
    data.flush()
    del data
    DescriptorStore.open(npy)  # without verify the array is not read
    with pytest.raises(SemlocInputError, match="row 7") as err:
        DescriptorStore.open(npy, verify=True)
    assert str(npy) in str(err.value)


# ---------------------------------------------------------------- extraction

IMAGE_SIZE = (72, 96)


@pytest.fixture(scope="module")
def tiny(synthtown_tiny) -> Path:
    return synthtown_tiny


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, save_untrained_checkpoint) -> tuple[Path, PlaceRecognitionModule]:
    """A checkpoint laid out as Lightning saves one, without running a Trainer."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "best-epoch=00.ckpt"
    datamodule = {
        "root": "elsewhere",
        "modality": "rgb",
        "image_size": IMAGE_SIZE,
        "mask_dir": None,
    }
    return path, save_untrained_checkpoint(path, datamodule).eval()


def _direct(module: PlaceRecognitionModule, table) -> np.ndarray:
    """Descriptors of ``table``'s RGB rows computed by the plain network, for comparison."""
    dataset = GeoImageDataset(table, build_transform(IMAGE_SIZE))
    images = torch.stack([dataset[i]["image"] for i in range(len(table))])
    with torch.no_grad():
        return module.net(images).numpy()


def test_extract_store_writes_one_store_per_traversal(tiny, checkpoint, tmp_path):
    path, module = checkpoint
    out = tmp_path / "stores"
    written = extract_store(path, tiny, out, split="val", batch_size=4, progress=False)

    table = read_dataset(tiny).select(split="val")
    assert [p.name for p in written] == [f"{t}.npy" for t in table.traversals]
    night = table.select(traversal="night")
    store = DescriptorStore.open(out / "night", verify=True)
    assert store.paths == night.df["path"].tolist()
    assert store.meta["traversal"] == "night" and store.meta["modality"] == "rgb"
    assert store.meta["model_id"].startswith("best-epoch=00[alexnet,netvlad8,rgb,72x96")
    assert len(store.meta["model_hash"]) == 64 and store.dim == module.net.descriptor_dim

    np.testing.assert_allclose(store.vectors, _direct(module, night), rtol=1e-4, atol=1e-5)

    # a rerun keeps complete stores untouched
    mtime = (out / "night.npy").stat().st_mtime_ns
    assert extract_store(path, tiny, out, split="val", progress=False) == written
    assert (out / "night.npy").stat().st_mtime_ns == mtime


def test_extract_store_resumes_an_interrupted_run(tiny, checkpoint, tmp_path, monkeypatch):
    path, module = checkpoint
    forward = PlaceRecognitionNet.forward
    seen: list[int] = []
    interrupt_at = [3]  # the batch on which the first run is interrupted

    def counting_forward(self, images):
        seen.append(len(images))
        if len(seen) == interrupt_at[0]:
            raise Interrupt
        return forward(self, images)

    monkeypatch.setattr(PlaceRecognitionNet, "forward", counting_forward)
    kwargs = {"traversal": "night", "batch_size": 4, "progress": False}
    with pytest.raises(Interrupt):
        extract_store(path, tiny, tmp_path, **kwargs)
    assert not (tmp_path / "night.json").exists()
    interrupt_at[0], seen[:] = 0, []
    extract_store(path, tiny, tmp_path, **kwargs)
    assert seen == [4, 1]  # 8 of the 13 rows were done before the interruption

    night = read_dataset(tiny).select(traversal="night")
    store = DescriptorStore.open(tmp_path / "night")
    np.testing.assert_allclose(store.vectors, _direct(module, night), rtol=1e-4, atol=1e-5)


def test_extract_store_errors_name_the_input(tiny, checkpoint, tmp_path):
    bad = tmp_path / "bad.ckpt"
    bad.write_text("not a checkpoint")
    with pytest.raises(SemlocInputError, match="bad.ckpt: not a readable checkpoint"):
        extract_store(bad, tiny, tmp_path / "out", progress=False)
    with pytest.raises(SemlocInputError, match="traversal=nowhere"):
        extract_store(checkpoint[0], tiny, tmp_path / "out", traversal="nowhere", progress=False)


@pytest.mark.slow
def test_evaluate_scores_a_checkpoint_as_its_plain_network_ranks(tiny, checkpoint, tmp_path):
    from semloc.cli import main
    from semloc.retrieval.metrics import evaluate
    from semloc.retrieval.search import exact_search

    path, module = checkpoint
    out = tmp_path / "report"
    argv = ["evaluate", "--data", str(tiny), "--methods", str(path), "thumbnail"]
    assert main([*argv, "--split", "test", "--out", str(out)]) == 0
    recall = json.loads((out / "report.json").read_text())["methods"][str(path)]["recall@n"]
    database, queries = read_dataset(tiny).database_and_queries("test")
    found = exact_search(_direct(module, queries), _direct(module, database), k=5)
    expected = evaluate(found.indices, queries, database, ns=(1, 5))["recall@N"]
    assert recall["1"] == pytest.approx(expected[1]) and recall["5"] == pytest.approx(expected[5])


def test_sharded_extraction_merges_into_the_single_run_store(tiny, checkpoint, tmp_path, capsys):
    path, _ = checkpoint
    base = ["extract", "--ckpt", str(path), "--data", str(tiny), "--split", "val"]
    base += ["--batch-size", "4"]
    assert main([*base, "--out", str(tmp_path / "whole")]) == 0
    for i in range(3):  # three "machines", each its own folder
        assert main([*base, "--shard", f"{i}/3", "--out", str(tmp_path / f"part{i}")]) == 0
    shard = DescriptorStore.open(tmp_path / "part1" / "night.shard-1-of-3")
    n = len(DescriptorStore.open(tmp_path / "whole" / "night"))
    assert shard.meta["shard"] == {"index": 1, "count": 3, "rows": [n // 3, 2 * n // 3], "of": n}
    parts = [str(tmp_path / f"part{i}") for i in (2, 0, 1)]  # in any order
    assert main(["extract", "--merge", *parts, "--out", str(tmp_path / "merged")]) == 0
    for sidecar in sorted((tmp_path / "whole").glob("*.json")):
        whole = DescriptorStore.open(sidecar)
        merged = DescriptorStore.open(tmp_path / "merged" / sidecar.name)
        assert merged.meta == whole.meta  # same rows, model, image pipeline, order
        np.testing.assert_allclose(merged.vectors, whole.vectors, rtol=0, atol=1e-6)

    capsys.readouterr()
    assert main(["extract", "--merge", *parts[:2], "--out", str(tmp_path / "m2")]) == 2
    assert "are not all 3 shards of it" in capsys.readouterr().err
    assert main([*base, "--shard", "3/3", "--out", str(tmp_path / "bad")]) == 2
    assert "expected i/N with 0 <= i < N, got '3/3'" in capsys.readouterr().err
