"""The end-to-end pipeline: config validation, stage caching, the quick run and its report."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from semloc.cli import main
from semloc.data.images import load_rgb
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.pipeline import cache, run_pipeline
from semloc.pipeline.config import load_config, validate
from semloc.pipeline.fit_stages import dotted_arguments
from semloc.pipeline.stages import STAGE_NAMES
from semloc.reporting.pipeline_report import hybrid_gains, write_pipeline_report
from semloc.reporting.report import compact_summary
from semloc.retrieval.metrics import evaluate
from semloc.retrieval.search import load_results
from semloc.weak import adjust_horizon, table_horizon

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "pipeline" / "synthtown.yaml"
METHODS = ("ld_netvlad", "sd_netvlad", "sd_handcrafted", "ld_keypoint", "hybrid_dl", "hybrid_fl")


# ------------------------------------------------------------------------------ config
def _raw() -> dict:
    return {
        "data": {"synthtown": "tiny"},
        "segmentation": {
            "source": "source-city",
            "teacher": {"config": "../segmentation/synthtown_source.yaml"},
            "retrain": {"config": "../segmentation/synthtown_retrain1.yaml"},
        },
        "netvlad": {
            "ld": {"config": "../netvlad/synthtown_rgb.yaml"},
            "sd": {"config": "../netvlad/synthtown_seg.yaml"},
        },
        "fusion": {"config": "../fusion/synthtown.yaml"},
    }


def test_validate_fills_defaults_and_resolves_fit_configs():
    cfg = validate(_raw(), CONFIG.parent)
    assert cfg["evaluation"] == {"radius_m": 25.0, "k": 10, "gallery_rows": 6, "batch_size": 64}
    assert cfg["netvlad"]["ld"]["config"] == str(REPO / "configs/netvlad/synthtown_rgb.yaml")
    assert len(cfg["fusion"]["config_sha256"]) == 64
    assert cfg["hybrid"]["pairs"] == {
        "hybrid_dl": {"inputs": ["ld_netvlad", "sd_netvlad"], "rule": "eq3.6"}
    }


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda r: r.update(extra={}), "extra: unknown section"),
        (lambda r: r["netvlad"]["ld"].update(epochs=3), "netvlad.ld.epochs: unknown field"),
        (lambda r: r["segmentation"].pop("teacher"), "segmentation.teacher: required field"),
        (lambda r: r.update(evaluation={"k": "ten"}), "evaluation.k: expected int"),
        (lambda r: r.update(evaluation={"k": True}), "evaluation.k: expected int"),
        (lambda r: r["data"].update(path="/x"), "exactly one of data.synthtown"),
        (lambda r: r["segmentation"].update(source_path="/x"), "exactly one of source"),
        (lambda r: r["fusion"].update(config="nope.yaml"), "fusion.config:"),
        (lambda r: r.update(hybrid={"pairs": {"h": ["ld_netvlad"]}}), "hybrid.pairs.h"),
        (lambda r: r.update(hybrid={"pairs": {"ld_netvlad": []}}), "a single method"),
        (lambda r: r.update(keypoint={"method": "surf"}), "keypoint.method"),
        (lambda r: r["data"].update(split_variants=[0, 0]), "data.split_variants: expected"),
        (lambda r: r["data"].update(split_variants=[-1]), "data.split_variants: expected"),
        (lambda r: r["data"].update(split_by="metres"), "data.split_by: one of length"),
        (lambda r: r["segmentation"].update(label_scales=[1, 0]), "label_scales: expected a"),
        (lambda r: r["segmentation"].update(label_scales=[]), "label_scales: expected a"),
        (lambda r: r["segmentation"].update(rounds=0), "segmentation.rounds: expected >= 1"),
        (
            lambda r: r["segmentation"].update(relabel_traversals=["night"]),
            "segmentation.relabel_traversals: only read with rounds > 1",
        ),
        (
            lambda r: r["segmentation"].update(rounds=2, selection="thesis"),
            "segmentation.rounds: several rounds need selection: class_balanced",
        ),
        (
            lambda r: r.update(
                hybrid={"pairs": {"h": {"inputs": ["ld_netvlad", "sd_netvlad"], "rule": "max"}}}
            ),
            "hybrid.pairs.h.rule",
        ),
    ],
)
def test_validate_names_the_bad_field(edit, message):
    raw = _raw()
    edit(raw)
    with pytest.raises(SemlocInputError, match=message):
        validate(raw, CONFIG.parent)


def test_quick_and_base_are_merged(tmp_path):
    assert load_config(CONFIG)["data"]["synthtown"] == "small"
    quick = load_config(CONFIG, quick=True)
    assert quick["data"]["synthtown"] == "tiny"
    assert quick["netvlad"]["ld"]["overrides"]["trainer"] == {
        "max_epochs": 1,
        "limit_train_batches": 8,
    }
    variant = tmp_path / "variant.yaml"
    variant.write_text(f"base: {CONFIG}\nevaluation: {{gallery_rows: 2}}\n")
    cfg = load_config(variant)  # the base's relative paths start at its own folder
    assert cfg["evaluation"]["gallery_rows"] == 2 and cfg["data"]["synthtown"] == "small"
    assert load_config(variant, quick=True)["evaluation"]["gallery_rows"] == 3  # quick wins
    assert cfg["netvlad"]["sd"]["config"] == str(REPO / "configs/netvlad/synthtown_seg.yaml")
    (tmp_path / "a.yaml").write_text("base: b.yaml\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\n")
    with pytest.raises(SemlocInputError, match="cycle"):
        load_config(tmp_path / "a.yaml")


@pytest.mark.parametrize("name", ["robotcar_seasons", "malaga_streetview", "synthtown_default"])
def test_shipped_configs_validate(name):
    cfg = load_config(REPO / "configs" / "pipeline" / f"{name}.yaml")
    assert set(cfg["hybrid"]["pairs"]) >= {"hybrid_dl"}


def test_dotted_arguments():
    args = dotted_arguments(
        {"trainer": {"max_epochs": 2, "logger": {"init_args": {"name": "tb"}}}, "x": None}
    )
    assert args == ["--trainer.max_epochs=2", "--trainer.logger.init_args.name=tb", "--x=null"]
    assert dotted_arguments({"data": {"stores": ["a", "b"], "flag": False}}) == [
        '--data.stores=["a", "b"]',
        "--data.flag=false",
    ]


# ------------------------------------------------------------------------------- cache
def test_stage_key_depends_on_settings_and_upstream():
    up = {"digest": "aaa"}
    key = cache.stage_key("s", {"k": 1}, [up])
    assert key == cache.stage_key("s", {"k": 1}, [{"digest": "aaa"}])
    assert key != cache.stage_key("s", {"k": 2}, [up])
    assert key != cache.stage_key("s", {"k": 1}, [{"digest": "bbb"}])
    assert key != cache.stage_key("t", {"k": 1}, [up])


def test_start_resumes_same_key_and_empties_otherwise(tmp_path):
    folder = tmp_path / "stage"
    assert cache.start(folder, "k1", fresh=False) is False
    (folder / "partial.bin").write_bytes(b"x")
    assert cache.start(folder, "k1", fresh=False) is True  # interrupted run, same settings
    assert (folder / "partial.bin").is_file()
    assert cache.start(folder, "k2", fresh=False) is False  # other settings: start over
    assert not (folder / "partial.bin").exists()
    (folder / "partial.bin").write_bytes(b"x")
    assert cache.start(folder, "k2", fresh=True) is False  # --force
    assert not (folder / "partial.bin").exists()
    record = cache.finish(folder, "k2", {"out": "x"}, 1.234)
    assert not (folder / cache.PENDING).exists()
    assert cache.finished_record(folder, "k2") == record
    assert cache.finished_record(folder, "k1") is None
    again = cache.finish(folder, "k2", {"out": "x"}, 1.5)
    assert again["digest"] != record["digest"]  # a rerun changes every key downstream


def test_a_resumed_stage_is_recorded_and_found(tmp_path):
    for name, resumed in (("teacher", True), ("retrain", False)):
        cache.start(tmp_path / name, "k", fresh=False)
        record = cache.finish(tmp_path / name, "k", {}, 1.0, resumed=resumed)
        assert record.get("resumed") is (True if resumed else None)
    assert cache.resumed_stages(tmp_path) == ["teacher"]


# ------------------------------------------------------------------------------- gains
def test_hybrid_gains_in_points_over_inputs_and_best_single():
    def m(r1: float, t5: float) -> dict:
        return {"recall@n": {"1": r1}, "top1_recall@d": {"5": t5}}

    methods = {
        "ld_netvlad": m(0.70, 0.40),
        "sd_netvlad": m(0.60, 0.45),
        "ld_keypoint": m(0.80, 0.30),
        "hybrid_dl": m(0.75, 0.50),
    }
    gains = hybrid_gains(methods, "hybrid_dl", ["ld_netvlad", "sd_netvlad"])
    assert gains["Recall@1 over inputs"] == {"over": "ld_netvlad", "points": 5.0}
    assert gains["Recall@1 over best_single"] == {"over": "ld_keypoint", "points": -5.0}
    assert gains["Top-1 recall@5m over inputs"] == {"over": "sd_netvlad", "points": 5.0}
    assert gains["Top-1 recall@5m over best_single"] == {"over": "sd_netvlad", "points": 5.0}


def test_compact_summary_keeps_the_schema_numbers():
    summary = {
        "recall@N": {1: 0.5, 2: 0.6, 5: 0.7, 10: 0.9},
        "top1_recall@D": {5: 0.1, 10: 0.2, 15: 0.25, 25: 0.4, 50: 0.8},
    }
    assert compact_summary(summary) == {
        "recall@n": {"1": 0.5, "5": 0.7, "10": 0.9},
        "top1_recall@d": {"5": 0.1, "10": 0.2, "25": 0.4, "50": 0.8},
    }


# ----------------------------------------------------------------------- the quick run
@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("pipeline")
    records = run_pipeline(CONFIG, out, quick=True, progress=False)
    return out, records


@pytest.mark.slow
def test_quick_run_runs_every_stage_and_writes_the_report(quick_run):
    out, records = quick_run
    assert list(records) == list(STAGE_NAMES)
    assert not any(r["skipped"] for r in records.values())
    report = json.loads((out / "report.json").read_text())
    assert report["split"] == "test"
    hybrids = json.loads((out / "search" / "hybrids.json").read_text())
    assert report["w_selected"] == hybrids["hybrid_dl"]["w"]
    adaptive = hybrids["hybrid_adaptive"]
    assert adaptive["rule"] == "adaptive" and adaptive["w"] == adaptive["adaptive"]["fixed_w"]
    assert "ci95" in report["gains"]["hybrid_adaptive"]["all"]["Recall@1 over inputs"]
    assert set(METHODS) <= set(report["methods"])
    for scores in report["methods"].values():
        assert set(scores["recall@n"]) == {"1", "5", "10"}
        assert set(scores["top1_recall@d"]) == {"5", "10", "25", "50"}
        assert all(0.0 <= v <= 1.0 for v in scores["recall@n"].values())
        r = scores["recall@n"]
        assert r["1"] <= r["5"] <= r["10"]
    _, queries = GeoImageTable.load(out / "masks" / "predicted").database_and_queries("test")
    assert set(report["per_condition"]) == set(queries.df["condition"])
    assert "hybrid_dl" in report["gains"] and "all" in report["gains"]["hybrid_dl"]
    markdown = (out / "report.md").read_text()
    assert "Gains of the hybrids" in markdown and "Condition: night" in markdown
    for png in ("recall_at_n.png", "top1_recall_at_d.png", "w_ablation_hybrid_dl.png"):
        assert (out / png).stat().st_size > 1000
    galleries = sorted(p.name for p in (out / "galleries").glob("*.png"))
    assert "ld_netvlad_fails_hybrid_dl_succeeds.png" in galleries
    assert "hybrid_dl_fails_ld_netvlad_succeeds.png" in galleries


@pytest.mark.slow
def test_a_report_of_resumed_stages_says_so(quick_run, tmp_path):
    _, records = quick_run
    outputs = {name: record["outputs"] for name, record in records.items()}
    md = write_pipeline_report(load_config(CONFIG, quick=True), outputs, tmp_path, ["teacher"])
    assert "Resumed after an interruption: teacher." in md.read_text()
    assert json.loads((tmp_path / "report.json").read_text())["resumed_stages"] == ["teacher"]


@pytest.mark.slow
def test_report_numbers_are_the_saved_lists_scored(quick_run):
    out, _ = quick_run
    database, queries = GeoImageTable.load(out / "masks" / "predicted").database_and_queries("test")
    ranked = load_results(out / "search" / "test")
    report = json.loads((out / "report.json").read_text())
    for method in METHODS:
        scores = evaluate(ranked[method].indices, queries, database, radius_m=25.0)
        assert report["methods"][method]["recall@n"]["1"] == pytest.approx(scores["recall@N"][1])
        assert report["methods"][method]["top1_recall@d"]["25"] == pytest.approx(
            scores["top1_recall@D"][25]
        )
    # the fused lists hold database rows of the test split, each at most once per query
    fused = ranked["hybrid_dl"].indices
    assert fused.max() < len(database)
    assert all(len(set(row)) == len(row) for row in fused)
    assert np.all(np.diff(ranked["hybrid_dl"].distances, axis=1) >= 0)


def _stage_outputs(out: Path, root: Path | None = None) -> dict[str, bytes]:
    """The bytes of every file a result depends on: descriptor stores, ranked lists, the
    masks' and pseudo labels' tables, the report's JSON, of the run in ``out`` (whose
    shared stages are in ``root``, ``out`` itself for one seed). Tables name their images
    by absolute path, so the run's folders are replaced by a placeholder in them."""
    files = [out / "report.json", out / "masks" / "predicted" / "manifest.csv"]
    files += sorted((out / "stores").rglob("*.npy")) + sorted((out / "search").rglob("*.npz"))
    files += sorted((out / "pseudo_labels" / "selected").rglob("*.csv"))
    folders = [str(out).encode(), str(root or out).encode()]

    def placeholder(data: bytes) -> bytes:
        for folder in folders:
            data = data.replace(folder, b"<run>")
        return data

    return {
        str(f.relative_to(out)): placeholder(f.read_bytes())
        if f.suffix == ".csv"
        else f.read_bytes()
        for f in files
    }


@pytest.fixture(scope="module")
def two_seed_run(tmp_path_factory) -> tuple[Path, dict]:
    """A ``--quick`` run of the demo config with seeds 0 and 1, in a fresh folder: its seed 0
    is a second, independent run of :func:`quick_run`'s settings."""
    return _quick_variant_run(tmp_path_factory.mktemp("two-seeds"), "seeds: [0, 1]\n")


@pytest.mark.slow
def test_two_identical_runs_give_byte_identical_outputs(quick_run, two_seed_run):
    """The seed-0 run of a two-seed pipeline trains with the same settings and seed as the
    one-seed run, in another folder: every result is byte for byte the same."""
    out, records = quick_run
    root, second = two_seed_run
    first_files = _stage_outputs(out)
    second_files = _stage_outputs(root / "seed-0", root)
    assert list(first_files) == list(second_files) and len(first_files) > 10
    differ = [name for name in first_files if first_files[name] != second_files[name]]
    assert not differ, f"files differ between two identical runs: {differ}"
    for name in ("teacher", "ld_netvlad", "pseudo_labels"):
        env = second[f"seed-0/{name}"]["environment"]
        assert env == records[name]["environment"]
        assert env["torch_threads"] >= 1 and env["versions"]["torch"]
    assert records["teacher"]["environment"]["seed"] == 0
    assert records["data"]["environment"]["seed"] is None  # shared by every seed


@pytest.mark.slow
def test_second_identical_call_skips_every_stage(quick_run, capsys):
    out, _ = quick_run
    assert main(["pipeline", "--config", str(CONFIG), "--quick", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"{len(STAGE_NAMES)} stages ({len(STAGE_NAMES)} unchanged and skipped)" in printed
    assert f"report: {out / 'report.md'}" in printed


@pytest.mark.slow
def test_force_reruns_the_stage_and_what_reads_it(quick_run):
    out, _ = quick_run
    before = (out / "report.json").stat().st_mtime_ns
    records = run_pipeline(CONFIG, out, quick=True, force=["search"], progress=False)
    rerun = {name for name, r in records.items() if not r["skipped"]}
    assert rerun == {"search", "report"}
    assert (out / "report.json").stat().st_mtime_ns > before


@pytest.mark.slow
def test_a_changed_setting_reruns_only_the_stages_that_read_it(quick_run, tmp_path):
    out, _ = quick_run
    variant = tmp_path / "variant.yaml"
    variant.write_text(f"base: {CONFIG}\nquick: {{evaluation: {{gallery_rows: 2}}}}\n")
    records = run_pipeline(variant, out, quick=True, progress=False)
    assert {name for name, r in records.items() if not r["skipped"]} == {"search", "report"}


def test_pipeline_cli_errors_are_one_line(tmp_path, capsys):
    missing = tmp_path / "missing.yaml"
    assert main(["pipeline", "--config", str(missing), "--out", str(tmp_path / "o")]) == 2
    assert f"{missing}: pipeline config not found" in capsys.readouterr().err
    code = main(["pipeline", "--config", str(CONFIG), "--out", str(tmp_path), "--force", "x"])
    assert code == 2
    assert "--force x: no such stage" in capsys.readouterr().err


# ---------------------------------------------------------------------------- gallery
def test_gallery_picks_the_disagreements(synthtown_tiny, tmp_path):
    from semloc.geo import pairwise_haversine
    from semloc.reporting.gallery import disagreements, plot_gallery, top1_correct

    table = GeoImageTable.load(synthtown_tiny)
    database, queries = table.database_and_queries("test")
    # a method that always answers database row 0, and one that answers the true nearest
    metres = pairwise_haversine(queries.latlon(), database.latlon())
    nearest = metres.argmin(axis=1)[:, None]
    constant = np.zeros_like(nearest)
    right = top1_correct(nearest, queries, database, radius_m=25.0)
    assert right.all()
    wrong = top1_correct(constant, queries, database, radius_m=25.0)
    assert np.array_equal(wrong, metres[:, 0] <= 25.0)
    picks = disagreements(wrong, right, rows=3)
    assert len(picks) == min(3, int((~wrong).sum())) and not wrong[picks].any()
    assert len(disagreements(right, wrong, rows=3)) == 0
    target = tmp_path / "g.png"
    ranked = {"constant": constant, "nearest": nearest}
    correct = {"constant": wrong, "nearest": right}
    plot_gallery(picks, queries, database, ranked, correct, target, "constant fails")
    assert target.stat().st_size > 5000


def test_a_second_pipeline_in_the_same_folder_is_refused(tmp_path):
    with cache.run_lock(tmp_path), pytest.raises(SemlocInputError, match=f"pid {os.getpid()}"):
        run_pipeline(CONFIG, tmp_path, quick=True, progress=False)
    with cache.run_lock(tmp_path):  # released: it can be taken again
        pass


def test_a_k_beyond_the_test_map_stops_before_any_training(tmp_path, capsys):
    variant = tmp_path / "variant.yaml"
    variant.write_text(f"base: {CONFIG}\nevaluation: {{k: 40}}\n")
    out = tmp_path / "run"
    argv = ["pipeline", "--config", str(variant), "--quick", "--out", str(out)]
    assert main(argv) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]  # after the data and split stages'
    assert last == (
        "semloc: error: evaluation.k: 40 is more than the 16 database images of the test "
        "split; expected at most 16"
    )
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["data", "split"]


def test_seeds_must_be_distinct_non_negative_integers(tmp_path):
    for bad in ("[0, 0]", "[]", "[-1]", "[zero]", "1.5"):
        variant = tmp_path / "seeds.yaml"
        variant.write_text(f"base: {CONFIG}\nseeds: {bad}\n")
        with pytest.raises(SemlocInputError, match="seeds: expected a list of distinct"):
            load_config(variant)
    assert load_config(CONFIG)["seeds"] == [0]


def _quick_variant_run(tmp_path: Path, settings: str, segmentation: str = "") -> tuple[Path, dict]:
    """A ``--quick`` run of the demo config plus ``settings`` (YAML lines) and
    ``segmentation`` fields; returns its folder and records."""
    variant = tmp_path / "variant.yaml"
    extra = f"segmentation: {{{segmentation}}}\n" if segmentation else ""
    variant.write_text(f"base: {CONFIG}\n{settings}{extra}")
    out = tmp_path / "run"
    return out, run_pipeline(variant, out, quick=True, progress=False)


@pytest.mark.slow
def test_a_multi_seed_run_reports_mean_std_and_gain_intervals(two_seed_run):
    out, records = two_seed_run
    assert {"data", "split", "seed-0/teacher", "seed-1/search", "report"} <= set(records)
    assert records["seed-1/teacher"]["environment"]["seed"] == 1
    report = json.loads((out / "report.json").read_text())
    per_seed = {s: json.loads((out / f"seed-{s}" / "report.json").read_text()) for s in (0, 1)}
    assert report["seeds"] == [0, 1]
    assert report["w_selected"] == [per_seed[s]["w_selected"] for s in (0, 1)]
    for method, scores in report["methods"].items():
        r1 = scores["recall@n"]["1"]
        values = [per_seed[s]["methods"][method]["recall@n"]["1"] for s in (0, 1)]
        assert r1["per_seed"] == pytest.approx(values, abs=1e-4)
        assert r1["mean"] == pytest.approx(np.mean(values), abs=1e-4)
        assert r1["std"] == pytest.approx(np.std(values, ddof=1), abs=1e-4)
    gain = report["gains"]["hybrid_dl"]["all"]["Recall@1 over inputs"]
    low, high = gain["ci95"]
    assert low <= high and low >= -100.0 and high <= 100.0
    # the two seeds trained different networks: their LD stores differ
    first = [sorted((out / f"seed-{s}" / "stores" / "ld").glob("*.npy"))[0] for s in (0, 1)]
    assert first[0].name == first[1].name
    stores = [np.load(path) for path in first]
    assert not np.array_equal(stores[0], stores[1])
    assert "mean ± standard deviation" in (out / "report.md").read_text()


@pytest.fixture(scope="module")
def variants_run(tmp_path_factory) -> tuple[Path, dict]:
    """One short ``--quick`` run of two split variants with the localization images moved
    to the source's horizon: the two features are tested on it (one run fits CI's time)."""
    # tiny's route is ~80 m: a 25 m gap leaves variant 2 no training section; what is
    # tested here does not depend on how well the networks train: one or two epochs each
    shorter = (
        "quick: {segmentation: {teacher: {overrides: {trainer: {max_epochs: 1}}}, "
        "retrain: {overrides: {trainer: {max_epochs: 2}}}}, "
        "fusion: {overrides: {trainer: {max_epochs: 1}}}}\n"
    )
    return _quick_variant_run(
        tmp_path_factory.mktemp("variants"),
        "data: {split_variants: [0, 2], split_gap_m: 15}\n" + shorter,
        "adjust_localization_horizon: true",
    )


@pytest.mark.slow
def test_split_variants_each_cut_their_split_and_the_report_averages_them(variants_run):
    out, records = variants_run
    assert {"data", "variant-0/split", "variant-2/search", "report"} <= set(records)
    splits = [GeoImageTable.load(out / f"variant-{v}" / "split") for v in (0, 2)]
    assert (splits[0].column("split") != splits[1].column("split")).mean() > 0.2
    report = json.loads((out / "report.json").read_text())
    assert report["runs"] == ["variant-0", "variant-2"]
    assert [entry["variant"] for entry in report["variants"]] == [0, 2]
    own = [json.loads((out / f"variant-{v}" / "report.json").read_text()) for v in (0, 2)]
    for method, scores in report["methods"].items():
        values = [r["methods"][method]["recall@n"]["1"] for r in own]
        assert scores["recall@n"]["1"]["mean"] == pytest.approx(np.mean(values), abs=1e-4)
        for entry, value in zip(report["variants"], values, strict=True):
            assert entry["methods"][method]["recall@n"]["1"]["mean"] == pytest.approx(
                value, abs=1e-4
            )
    assert "Split variant 2" in (out / "report.md").read_text()


@pytest.mark.slow
def test_localization_images_moved_to_the_source_horizon_feed_ld_and_sd(variants_run):
    out, records = variants_run
    localization = Path(records["variant-0/pseudo_labels"]["outputs"]["localization"])
    assert localization.name == "localization_adjusted"
    levels = json.loads((localization / "horizon.json").read_text())
    assert levels["target_horizon"] == pytest.approx(0.35, abs=0.05)  # the source city's
    # the images' own level: measured on the teacher's masks (a 1-epoch teacher here)
    predicted = GeoImageTable.load(out / "variant-0" / "pseudo_labels" / "predicted")
    assert levels["source_horizon"] == pytest.approx(table_horizon(predicted, max_images=200))
    table = GeoImageTable.load(localization)
    assert all(p.startswith(str(localization / "rgb")) for p in table.paths())
    original = GeoImageTable.load(out / "variant-0" / "pseudo_labels" / "localization")
    expected, _ = adjust_horizon(
        load_rgb(original.paths()[0]), None, levels["source_horizon"], levels["target_horizon"]
    )
    np.testing.assert_array_equal(load_rgb(table.paths()[0]), expected)
    masks = GeoImageTable.load(records["variant-0/masks"]["outputs"]["table"])
    assert len(masks) == len(table)
    stores = out / "variant-0" / "stores" / "ld"
    store = json.loads(next(stores.glob("*.json")).read_text())
    assert all(p.startswith(str(localization / "rgb")) for p in store["paths"])
