"""Choosing a hybrid on validation queries, the fallback to the better input, and the
hybrids of `semloc evaluate` (W chosen on queries that are not scored)."""

import json

import numpy as np
import pytest
from test_hybrid import _synthetic, _tables

from semloc.cli import main
from semloc.errors import SemlocInputError
from semloc.retrieval.list_fusion.choice import choose_hybrid
from semloc.retrieval.list_fusion.rules import fuse
from semloc.retrieval.search import SearchResult


@pytest.fixture(scope="module")
def tiny(synthtown_tiny):
    return synthtown_tiny


def _ld_right_sd_wrong(m: int) -> tuple[SearchResult, SearchResult]:
    """LD ranks each query's positive first; SD ranks a wrong image first, confidently."""
    worse, better = _synthetic(m, sd_better=False)  # (sd, ld)
    return better, worse


def test_a_hybrid_that_cannot_beat_its_better_input_falls_back_to_it():
    queries, database = _tables(8)
    ld, sd = _ld_right_sd_wrong(8)
    choice = choose_hybrid(ld, sd, queries, database, "eq3.6", k=3, fallback=True)
    # Eq. 3.6 at the chosen W (0) also gets every query right: equal to LD is not better
    assert choice.validation == {"recall@1": 1.0, "ld_recall@1": 1.0, "sd_recall@1": 0.0}
    assert choice.fallback == "ld" and choice.w == 0.0
    got = choice.apply(ld, sd, k=3)
    assert np.array_equal(got.indices, ld.indices) and np.array_equal(got.distances, ld.distances)
    assert choice.to_dict()["fallback"] == "ld"


def test_without_fallback_the_fused_lists_are_kept_as_the_thesis_fuses_them():
    queries, database = _tables(8)
    ld, sd = _ld_right_sd_wrong(8)
    choice = choose_hybrid(ld, sd, queries, database, "eq3.6", k=3, fallback=False)
    assert choice.fallback is None
    expected = fuse(sd, ld, choice.w, 3)
    assert np.array_equal(choice.apply(ld, sd, 3).indices, expected.indices)


def test_a_hybrid_that_beats_both_inputs_is_used():
    # queries 0-3: LD right and confident, SD wrong and unsure; 4-7 the other way round
    queries, database = _tables(8)
    i = np.arange(8)[:, None]
    right = SearchResult(3 * i + [0, 1, 2], np.tile([0.1, 0.9, 1.0], (8, 1)))
    wrong = SearchResult(3 * i + [1, 0, 2], np.tile([0.5, 0.55, 1.0], (8, 1)))
    first = i[:, 0] < 4

    def mix(a: SearchResult, b: SearchResult) -> SearchResult:
        rows = first[:, None]
        return SearchResult(
            np.where(rows, a.indices, b.indices), np.where(rows, a.distances, b.distances)
        )

    ld, sd = mix(right, wrong), mix(wrong, right)
    choice = choose_hybrid(ld, sd, queries, database, "linear", k=3, fallback=True)
    assert choice.validation == {"recall@1": 1.0, "ld_recall@1": 0.5, "sd_recall@1": 0.5}
    assert choice.fallback is None and 0.0 < choice.w < 1.0


def test_a_given_w_is_used_and_checked():
    queries, database = _tables(4)
    ld, sd = _ld_right_sd_wrong(4)
    assert choose_hybrid(ld, sd, queries, database, "linear", k=3, w=0.3).w == 0.3
    with pytest.raises(SemlocInputError, match=r"W must be in \[0, 1\]"):
        choose_hybrid(ld, sd, queries, database, "linear", k=3, w=1.5)
    with pytest.raises(SemlocInputError, match="adaptive"):
        choose_hybrid(ld, sd, queries, database, "adaptive", k=3, w=0.3)
    with pytest.raises(SemlocInputError, match="rule must be one of"):
        choose_hybrid(ld, sd, queries, database, "max", k=3)


def _report(out):
    return json.loads((out / "report.json").read_text())


@pytest.mark.slow
def test_evaluate_chooses_w_on_the_val_split_and_scores_the_test_split(tiny, tmp_path):
    out = tmp_path / "r"
    argv = ["evaluate", "--data", str(tiny), "--methods", "thumbnail", "--split", "test"]
    argv += ["--hybrid", "thumbnail", "sd_handcrafted_gt", "--out", str(out)]
    assert main(argv) == 0
    report = _report(out)
    name = "eq3.6(thumbnail + sd_handcrafted_gt)"
    hybrid = report["hybrids"][name]
    assert hybrid["inputs"] == ["thumbnail", "sd_handcrafted_gt"]  # the SD input was added
    assert hybrid["validation_queries"].endswith("from the val split")
    assert set(report["methods"]) == {"thumbnail", "sd_handcrafted_gt", name}
    from semloc.data.readers import read_dataset

    test_queries = read_dataset(tiny).database_and_queries("test")[1]
    assert report["scored_queries"] == len(test_queries)
    r1 = {m: report["methods"][m]["recall@n"]["1"] for m in report["methods"]}
    if hybrid["fallback"] is not None:  # the fallback's test scores are its input's
        assert r1[name] == r1[hybrid["inputs"][hybrid["fallback"] == "sd"]]
    markdown = (out / "report.md").read_text()
    assert "## Hybrids" in markdown and "w_ablation_0.png" in markdown  # the swept W's curve
    assert (out / "w_ablation_0.png").stat().st_size > 0


@pytest.mark.slow
def test_without_a_val_split_w_is_chosen_on_a_seeded_half_and_the_other_half_scored(tiny, tmp_path):
    runs = []
    for seed, folder in ((0, "a"), (0, "b"), (1, "c")):
        out = tmp_path / folder
        argv = ["evaluate", "--data", str(tiny), "--methods", "thumbnail", "sd_handcrafted_gt"]
        argv += ["--hybrid", "thumbnail", "sd_handcrafted_gt", "--fuse", "linear"]
        assert main([*argv, "--seed", str(seed), "--out", str(out)]) == 0
        runs.append(_report(out))
    from semloc.data.readers import read_dataset

    queries = read_dataset(tiny).database_and_queries()[1]
    half = len(queries) // 2
    name = "linear(thumbnail + sd_handcrafted_gt)"
    assert runs[0]["scored_queries"] == len(queries) - half
    assert runs[0]["hybrids"][name]["validation_queries"] == f"{half} from a seeded half (seed 0)"
    assert runs[0]["methods"] == runs[1]["methods"]  # same seed, same report
    for run in runs:  # every method is scored on the same (scored) queries
        counts = {m: run["results"][m]["n_queries"] for m in run["methods"]}
        assert set(counts.values()) == {len(queries) - half}


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--fuse", "max"], "--fuse"),
        (["--w", "1.5"], "--w"),
        (["--fuse", "adaptive", "--w", "0.5"], "--w"),
    ],
)
def test_bad_hybrid_options_are_one_line_errors(tiny, tmp_path, capsys, extra, needle):
    argv = ["evaluate", "--data", str(tiny), "--methods", "thumbnail"]
    argv += ["--hybrid", "thumbnail", "sd_handcrafted_gt", *extra, "--out", str(tmp_path / "r")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_an_sd_checkpoint_with_a_segmenter_describes_its_masks_as_the_zoo_does(
    tiny, tmp_path, save_untrained_checkpoint
):
    from semloc.data.readers import read_dataset
    from semloc.retrieval.metrics import evaluate
    from semloc.retrieval.search import exact_search
    from semloc.zoo import describe_semantic, load
    from semloc.zoo.export import export_checkpoint

    checkpoint = tmp_path / "sd.ckpt"
    save_untrained_checkpoint(checkpoint, {"modality": "segmentation", "image_size": [72, 96]})
    segmenter = "deeplab-synthtown-small"
    out = tmp_path / "r"
    argv = ["evaluate", "--data", str(tiny), "--methods", str(checkpoint), "--split", "test"]
    assert main([*argv, "--segmenter", segmenter, "--out", str(out)]) == 0
    got = _report(out)["methods"][str(checkpoint)]["recall@n"]

    database, queries = read_dataset(tiny).database_and_queries("test")
    sd = load(export_checkpoint(checkpoint, tmp_path / "bundle"))
    db, q = (
        describe_semantic(load(segmenter), sd, [t.resolve(p) for p in t.paths()])
        for t in (database, queries)
    )
    found = exact_search(q, db, k=min(20, len(database)))
    expected = evaluate(found.indices, queries, database, radius_m=25.0)["recall@N"]
    assert [got[n] for n in ("1", "5", "10")] == pytest.approx([expected[n] for n in (1, 5, 10)])
