"""`semloc predict`, `extract` and `test` on a trained checkpoint: `semloc predict` writes
the stores of `semloc extract`, and a dataset with explicit ground truth (VPR-Bench, no
GPS) goes through the datamodule, `semloc extract` and `semloc test`.

A real model: a NetVLAD trained from the `netvlad-ld-synthtown-tiny` card's config on
SynthTown `tiny` (1 epoch).
"""

from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from semloc.cli import main
from semloc.data.datamodule import GeoDataModule
from semloc.data.descriptor_store import DescriptorStore
from semloc.data.images import load_rgb
from semloc.data.readers import read_dataset
from semloc.errors import SemlocInputError
from semloc.geo import nearest_neighbour
from semloc.retrieval.search import exact_search
from semloc.zoo.cards import REPO_ZOO

CONFIG = REPO_ZOO.parent / "configs" / "zoo" / "netvlad-ld-synthtown-tiny.yaml"
SAMPLES = sorted((REPO_ZOO / "samples").glob("*.png"))


def _lightning(command: str, data: Path, runs: Path, *extra: str) -> int:
    """`semloc <command>` with the tiny card's config on ``data``, logging under ``runs``."""
    return main(
        [command, "--config", str(CONFIG), f"--data.root={data}", "--data.generate=null"]
        + [f"--trainer.default_root_dir={runs}", f"--trainer.logger.init_args.save_dir={runs}"]
        + list(extra)
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("advertised-runs")


@pytest.fixture(scope="module")
def checkpoint(synthtown_tiny, runs) -> Path:
    assert _lightning("fit", synthtown_tiny, runs) == 0
    (best,) = runs.glob("*/version_0/checkpoints/best-*.ckpt")
    return best


def _stores(folder: Path) -> dict[str, DescriptorStore]:
    return {p.stem: DescriptorStore.open(p, verify=True) for p in folder.glob("*.npy")}


# ------------------------------------------------------------------------ semloc predict
@pytest.mark.slow
def test_predict_writes_the_stores_of_extract(checkpoint, synthtown_tiny, runs, tmp_path, capsys):
    predicted, extracted = tmp_path / "predicted", tmp_path / "extracted"
    ckpt = f"--ckpt_path={checkpoint}"
    traversals = read_dataset(synthtown_tiny).traversals
    capsys.readouterr()
    assert _lightning("predict", synthtown_tiny, runs, ckpt, f"--out={predicted}") == 0
    printed = [line for line in capsys.readouterr().out.splitlines() if line.endswith(".npy")]
    assert printed == [str(predicted / f"{name}.npy") for name in traversals]
    argv = ["extract", "--ckpt", str(checkpoint), "--data", str(synthtown_tiny)]
    assert main([*argv, "--out", str(extracted)]) == 0
    got, expected = _stores(predicted), _stores(extracted)
    assert set(got) == set(expected) == set(traversals)
    for name, store in expected.items():
        assert got[name].meta == store.meta  # same rows, model id and hash, ...
        assert got[name].dim == 768 and len(got[name]) == len(store) > 0
        assert np.allclose(got[name].vectors, store.vectors, atol=1e-5), name

    capsys.readouterr()
    assert _lightning("predict", synthtown_tiny, runs, ckpt) == 2  # no --out
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "out" in err, err


# ------------------------------------------------------- explicit ground truth, no GPS
@pytest.fixture
def vprbench(synthtown_tiny, tmp_path) -> Path:
    """A VPR-Bench folder: 4 overcast-reference frames as ref/, 3 night frames as query/,
    each query's positive the reference nearest to it (by the SynthTown positions, which
    the folder does not keep); images shrunk to 48x64."""
    table = read_dataset(synthtown_tiny)
    refs = table.select(traversal="overcast-reference").subset([0, 12, 24, 36])
    queries = table.select(traversal="night").subset([1, 5, 9])
    root = tmp_path / "vpr"
    for folder, rows in (("ref", refs), ("query", queries)):
        (root / folder).mkdir(parents=True)
        for i, path in enumerate(rows.paths()):
            image = Image.fromarray(load_rgb(rows.resolve(path))).resize((64, 48))
            image.save(root / folder / f"{i:04d}.png")
    nearest, _ = nearest_neighbour(queries.latlon(), refs.latlon())
    lines = [f"{q},{r}" for q, r in enumerate(nearest)]
    (root / "ground_truth.csv").write_text("query_index,positive_ref_indices\n" + "\n".join(lines))
    return root


@pytest.mark.slow
def test_a_dataset_without_gps_is_evaluated_by_its_positives(checkpoint, vprbench, tmp_path):
    dm = GeoDataModule(str(vprbench), image_size=(72, 96))
    dm.setup("test")
    database, queries = dm.split("test")
    assert (len(database), len(queries)) == (4, 3) and dm.loader_roles("test") == [
        "database",
        "queries",
    ]
    assert queries.positives is not None and len(queries.positives) == 3
    with pytest.raises(SemlocInputError, match="geographic splits need lat/lon"):
        GeoDataModule(str(vprbench)).setup("fit")
    with pytest.raises(SemlocInputError, match="geographic splits need lat/lon"):
        GeoDataModule(str(vprbench), resplit=True).setup("test")

    stores = tmp_path / "stores"
    argv = ["extract", "--ckpt", str(checkpoint), "--data", str(vprbench), "--out", str(stores)]
    assert main(argv) == 0
    described = _stores(stores)
    assert {name: len(s) for name, s in described.items()} == {"ref": 4, "query": 3}
    assert described["query"].paths == queries.paths()

    # `semloc test` scores the whole table by its positives: recall@1 as computed here
    runs = tmp_path / "runs"
    assert _lightning("test", vprbench, runs, f"--ckpt_path={checkpoint}") == 0
    (events,) = runs.glob("*/version_0")
    logged = EventAccumulator(str(events)).Reload().Scalars("test/recall@1")[-1].value
    top1 = exact_search(described["query"].vectors, described["ref"].vectors, k=1).indices[:, 0]
    positives = [queries.positives[q] for q in queries.paths()]
    hits = [database.paths()[j] in p for j, p in zip(top1, positives, strict=True)]
    assert logged == pytest.approx(np.mean(hits))
