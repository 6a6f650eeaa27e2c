"""The `semloc` command line: stable interfaces and one-line user errors (exit code 2)."""

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import one_line_error

from semloc.cli import main

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny(synthtown_tiny) -> Path:
    """SynthTown `tiny`, seed 0, shared by the session: read-only (copy it to change it)."""
    return synthtown_tiny


def _tree_hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.suffix in (".png", ".csv")
    }


@pytest.mark.slow
def test_synthtown_is_byte_identical_across_runs(tiny, tmp_path):
    """The command line writes, byte for byte, what the session's library call wrote."""
    again = tmp_path / "again"
    assert main(["data", "synthtown", "--preset", "tiny", "--out", str(again), "--seed", "0"]) == 0
    first, second = _tree_hashes(tiny), _tree_hashes(again)
    assert len(first) > 20 and "manifest.csv" in first
    assert first == second


def test_data_info_json_counts(tiny, capsys):
    assert main(["data", "info", str(tiny), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    trav = info["traversals"]
    assert trav["overcast-reference"]["database"] > 0
    assert {"night", "snow", "streetview"} <= set(trav)
    assert all("query" in c for name, c in trav.items() if name != "overcast-reference")
    total = sum(c.get("database", 0) + c.get("query", 0) for c in trav.values())
    assert total == info["images"]
    splits = trav["overcast-reference"]["splits"]
    assert {"train/database", "val/database", "test/database"} <= set(splits)


def test_nonexistent_folder_exits_2_without_traceback():
    proc = subprocess.run(
        [sys.executable, "-m", "semloc", "data", "info", "/nonexistent"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()]
    assert "/nonexistent" in proc.stderr and "Traceback" not in proc.stderr


def test_unknown_preset(capsys, tmp_path):
    one_line_error(
        capsys, ["data", "synthtown", "--preset", "huge", "--out", str(tmp_path)], "huge", "tiny"
    )


def test_output_directory_not_writable(capsys, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    one_line_error(
        capsys,
        ["data", "synthtown", "--preset", "tiny", "--out", str(blocker / "sub")],
        str(blocker / "sub"),
        "not writable",
    )


def test_manifest_with_nan_coordinates(capsys, tmp_path):
    (tmp_path / "manifest.csv").write_text(
        "path,traversal,role,lat,lon\na.png,ref,database,36.7,-4.4\nb.png,ref,query,nan,-4.4\n"
    )
    one_line_error(capsys, ["data", "info", str(tmp_path)], "manifest.csv", "NaN", "rows 1")


def test_corrupt_image_is_named(capsys, tiny, tmp_path):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(tiny, data)
    victim = sorted((data / "night" / "rgb").glob("*.png"))[0]
    victim.write_bytes(b"\x89PNG\r\n\x1a\n broken")
    one_line_error(
        capsys,
        ["evaluate", "--data", str(data), "--methods", "thumbnail", "--out", str(tmp_path / "r")],
        str(victim),
        "corrupt",
    )


def test_bad_size_argument(capsys, tmp_path):
    one_line_error(
        capsys,
        ["data", "synthtown", "--preset", "tiny", "--out", str(tmp_path), "--size", "big"],
        "WxH",
    )


def test_segment_adjust_horizon_moves_source_city_to_target(tiny, tmp_path, capsys):
    from semloc.data.table import GeoImageTable
    from semloc.weak import table_horizon

    out = tmp_path / "adjusted"
    argv = ["segment", "adjust-horizon", "--source", str(tiny / "source-city")]
    assert main([*argv, "--target", str(tiny), "--out", str(out)]) == 0
    target = table_horizon(GeoImageTable.load(tiny))
    before = table_horizon(GeoImageTable.load(tiny / "source-city"))
    after = table_horizon(GeoImageTable.load(out))
    assert abs(before - target) > 0.1  # the source city is pitched differently
    assert abs(after - target) < 0.03


def _imported_after(statement: str, modules: tuple[str, ...]) -> list[str]:
    """Which of ``modules`` a fresh interpreter has imported after running ``statement``."""
    listed = f"','.join(m for m in {modules!r} if m in sys.modules)"
    code = f"import sys; {statement}; sys.__stdout__.write({listed})"
    found = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return [m for m in found.stdout.strip().split(",") if m]


def test_the_command_line_is_built_without_importing_the_heavy_libraries():
    # `semloc --help` must start fast: torch & co. are imported by the commands that use them
    heavy = (
        "torch",
        "pandas",
        "scipy",
        "lightning",
        "matplotlib",
        "PIL",
        "torchmetrics",
        "aiohttp",
    )
    assert _imported_after("import semloc.cli as cli; cli.build_parser()", heavy) == []
    assert _imported_after("import semloc.cli, torch", heavy) == ["torch"]  # the probe sees one


def test_localize_imports_no_training_or_plotting_library():
    # `semloc localize` is a cold start per image: only what inference needs is imported
    unused = (
        *("albumentations", "lightning", "torchmetrics", "matplotlib", "scipy", "tensorboard"),
        *("segmentation_models_pytorch", "torchvision", "torch._dynamo"),  # 3 s of imports
        "pandas",  # the map's paths and positions are read with csv (semloc.zoo.map_rows)
    )
    image = REPO / "zoo" / "samples" / "night-000112.png"
    run = (
        "import contextlib, io; from semloc.cli import main; "
        "contextlib.redirect_stdout(io.StringIO()).__enter__(); "
        f"main(['localize', '--bundle', 'localizer-synthtown-small', {str(image)!r}, '--json'])"
    )
    assert _imported_after(run, unused) == []


@pytest.mark.slow
def test_evaluate_reports_each_difference_with_its_paired_interval(tiny, tmp_path):
    out = tmp_path / "r"
    argv = ["evaluate", "--data", str(tiny), "--methods", "thumbnail", "sd_handcrafted_gt"]
    assert main([*argv, "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    r1 = {m: report["methods"][m]["recall@n"]["1"] for m in ("thumbnail", "sd_handcrafted_gt")}
    for method, other in (("thumbnail", "sd_handcrafted_gt"), ("sd_handcrafted_gt", "thumbnail")):
        gain = report["comparisons"][method]["all"]["Recall@1 over best other"]
        assert gain["over"] == other
        assert gain["points"] == pytest.approx(100 * (r1[method] - r1[other]), abs=0.01)
        low, high = gain["ci95"]
        assert low <= gain["points"] <= high
    # the two directions are one difference seen from both sides
    a = report["comparisons"]["thumbnail"]["all"]["Recall@1 over best other"]
    b = report["comparisons"]["sd_handcrafted_gt"]["all"]["Recall@1 over best other"]
    assert a["points"] == -b["points"]
    assert "Differences between the methods" in (out / "report.md").read_text()


def test_evaluate_reads_any_format_and_scores_explicit_positives(tmp_path):
    import numpy as np
    from PIL import Image

    data = tmp_path / "vpr"
    for folder in ("query", "ref"):
        (data / folder).mkdir(parents=True)
    for i in range(3):  # three distinct scenes; each query is its reference, pixel for pixel
        scene = np.zeros((24, 32, 3), dtype=np.uint8)
        scene[:, i * 10 : i * 10 + 10] = 255
        for folder in ("query", "ref"):
            Image.fromarray(scene).save(data / folder / f"{i:04d}.png")
    # query 0's listed positive is ref 1: its (correct-looking) top match counts as a miss
    (data / "ground_truth.csv").write_text("query_index,positive_ref_indices\n0,1\n1,1\n2,2\n")
    out = tmp_path / "report"
    argv = ["evaluate", "--data", str(data), "--methods", "thumbnail", "--out", str(out)]
    assert main([*argv, "--format", "vprbench"]) == 0
    recall = json.loads((out / "report.json").read_text())["methods"]["thumbnail"]["recall@n"]
    assert recall["1"] == pytest.approx(2 / 3)
    assert main([*argv[:-1], str(tmp_path / "auto")]) == 0  # the format is detected
    assert main([*argv, "--format", "nonsense"]) == 2


@pytest.mark.slow
def test_evaluate_scores_zoo_models_as_the_library_describes_them(tiny, tmp_path, capsys):
    from semloc.data.readers import read_dataset
    from semloc.retrieval.metrics import evaluate
    from semloc.retrieval.search import exact_search
    from semloc.zoo import describe_semantic, load

    ld, sd, seg = (
        "netvlad-ld-synthtown-tiny",
        "netvlad-sd-synthtown-small",
        "deeplab-synthtown-small",
    )
    out = tmp_path / "report"
    argv = ["evaluate", "--data", str(tiny), "--methods", ld, sd, "--segmenter", seg]
    assert main([*argv, "--split", "test", "--out", str(out)]) == 0
    methods = json.loads((out / "report.json").read_text())["methods"]

    database, queries = read_dataset(tiny).database_and_queries("test")
    paths = [[t.resolve(p) for p in t.paths()] for t in (database, queries)]
    described = {
        ld: [load(ld).describe(images).numpy() for images in paths],
        sd: [describe_semantic(load(seg), load(sd), images) for images in paths],
    }
    for name, (db, q) in described.items():
        found = exact_search(q, db, k=min(20, len(db)))
        expected = evaluate(found.indices, queries, database, ns=(1, 5))["recall@N"]
        assert methods[name]["recall@n"]["1"] == pytest.approx(expected[1])
        assert methods[name]["recall@n"]["5"] == pytest.approx(expected[5])
    assert main(["evaluate", "--data", str(tiny), "--methods", sd, "--out", str(out)]) == 2
    assert "give --segmenter CARD|BUNDLE" in capsys.readouterr().err


@pytest.mark.slow
def test_evaluate_fuses_the_ld_and_the_segmenter_plus_sd_method_given(tiny, tmp_path, capsys):
    ld, seg_sd = "netvlad-ld-synthtown-tiny", "deeplab-synthtown-small+netvlad-sd-synthtown-small"
    argv = ["evaluate", "--data", str(tiny), "--split", "test", "--methods", ld]
    out, named = tmp_path / "plus", tmp_path / "flag"
    assert main([*argv, seg_sd, "--fuse", "linear", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    hybrid = f"linear({ld} + {seg_sd})"  # --fuse alone pairs the two learnt methods
    assert set(report["methods"]) == {ld, seg_sd, hybrid}
    assert "25" in report["methods"][hybrid]["top1_recall@d"]  # SynthTown has positions
    record = report["hybrids"][hybrid]
    assert record["inputs"] == [ld, seg_sd] and 0.0 <= record["w_selected"] <= 1.0
    assert record["fallback"] in (None, "ld", "sd")
    # SEGMENTER+SD is the SD model on that segmenter's masks, as --segmenter gives them
    sd, seg = seg_sd.split("+")[1], seg_sd.split("+")[0]
    assert main([*argv, sd, "--segmenter", seg, "--out", str(named)]) == 0
    by_flag = json.loads((named / "report.json").read_text())["methods"][sd]
    assert report["methods"][seg_sd] == by_flag
    assert main([*argv, "--fuse", "linear", "--out", str(tmp_path / "one")]) == 2
    assert "fuses two learnt methods (LD then SD)" in capsys.readouterr().err
    assert main([*argv, f"{seg}+{ld}", "--out", str(tmp_path / "rgb")]) == 2
    assert "is not an SD model" in capsys.readouterr().err
