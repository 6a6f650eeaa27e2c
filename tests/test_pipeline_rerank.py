"""The pipeline's ``rerank`` block: checked in the dry parse, run as a stage on the
search stage's lists (here SynthTown ``tiny``'s thumbnail lists, its ground-truth masks
standing in for the masks stage's), resumed from its files, and reported beside the
global lists."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from test_pipeline import CONFIG, _raw

from semloc.data.readers import read_dataset
from semloc.errors import SemlocInputError
from semloc.pipeline.config import validate
from semloc.pipeline.rerank_stage import run_rerank
from semloc.pipeline.stages import stages_for
from semloc.reporting.pipeline_report import write_pipeline_report
from semloc.retrieval.scoring import rank_methods
from semloc.retrieval.search import load_results, save_results

BLOCK = {"methods": ["ld_netvlad"], "k": 3, "semantic": ["static", "fitted"]}


def test_the_rerank_block_is_checked_and_adds_its_stage_before_the_report():
    plain = validate(_raw(), CONFIG.parent)
    assert plain["rerank"]["methods"] == [] and "rerank" not in [s.name for s in stages_for(plain)]
    cfg = validate({**_raw(), "rerank": BLOCK}, CONFIG.parent)
    assert cfg["rerank"]["semantic"] == ["static", "fitted"] and cfg["rerank"]["size"] == [240, 320]
    names = [s.name for s in stages_for(cfg)]
    assert names[-2:] == ["rerank", "report"]
    assert stages_for(cfg)[-1].inputs == ("masks", "search", "rerank")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        ({"methods": ["ld_sift"]}, "rerank.methods: 'ld_sift' is not one of"),
        ({"k": 11}, "rerank.k: at most evaluation.k (10)"),
        ({"semantic": "cars"}, "rerank.semantic: expected none, filter, static, fitted"),
        ({"matcher": "surf"}, "rerank.matcher: expected one of"),
        ({"size": [240]}, "rerank.size"),
        ({"colour": 1}, "rerank.colour: unknown field"),
    ],
)
def test_a_bad_rerank_block_is_one_line_before_any_stage(edit, message):
    with pytest.raises(SemlocInputError, match=re.escape(message)) as err:
        validate({**_raw(), "rerank": {**BLOCK, **edit}}, CONFIG.parent)
    assert "\n" not in str(err.value)


@pytest.fixture(scope="module")
def searched(synthtown_tiny, tmp_path_factory):
    """A finished search stage's folder: the thumbnail baseline's top-10 lists of the val
    and test splits, under the name of the method they stand for."""
    results = tmp_path_factory.mktemp("search")
    table = read_dataset(synthtown_tiny)
    for split in ("val", "test"):
        database, queries = table.database_and_queries(split)
        found = rank_methods(database, queries, ["thumbnail"], progress=False)["thumbnail"]
        save_results({"ld_netvlad": found}, results / split)
    return synthtown_tiny, results


@pytest.mark.slow
def test_the_stage_reranks_fits_on_val_resumes_and_reports(searched, tmp_path):
    tiny, results = searched
    cfg = validate({**_raw(), "rerank": BLOCK}, CONFIG.parent)
    folder = tmp_path / "rerank"
    outputs = run_rerank(cfg, str(tiny), str(results), folder)
    plain = "ld_netvlad+rerank-sift"
    names = {plain, f"{plain}+sem-static", f"{plain}+sem-fitted"}
    assert set(outputs["reranked"]) == names
    static = outputs["reranked"]["ld_netvlad+rerank-sift+sem-static"]
    assert static["plain"] == "ld_netvlad+rerank-sift" and static["class_weights"]["Tree"] == 1.0
    fitted = outputs["reranked"]["ld_netvlad+rerank-sift+sem-fitted"]["class_weights"]
    # plain where the weights do not beat it on val, else dropped classes stay out
    assert fitted is None or fitted["Sky"] == fitted["Car"] == 0.0
    test = load_results(folder / "test")
    global_test = load_results(results / "test")["ld_netvlad"]
    for name in names:  # the top 3 reordered, the tail kept
        assert (np.sort(test[name].indices[:, :3]) == np.sort(global_test.indices[:, :3])).all()
        assert (test[name].indices[:, 3:] == global_test.indices[:, 3:]).all()
    # resumed: the evidence and the features are read back, the lists come out the same
    kept = {p: p.stat().st_mtime_ns for p in (folder / "evidence").iterdir()}
    again = run_rerank(cfg, str(tiny), str(results), folder)
    assert again["reranked"] == outputs["reranked"]
    assert {p: p.stat().st_mtime_ns for p in (folder / "evidence").iterdir()} == kept
    md = write_pipeline_report(
        cfg,
        {
            "masks": {"table": str(tiny)},
            "search": {"results": str(results), "hybrids": {}},
            "rerank": outputs,
        },
        tmp_path / "report",
    )
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert names <= set(report["methods"]) and "ld_netvlad" in report["methods"]
    gain = report["rerank_gains"]["ld_netvlad+rerank-sift"]["all"]["Recall@1 over global"]
    r1 = report["methods"]
    expected = 100 * (
        r1["ld_netvlad+rerank-sift"]["recall@n"]["1"] - r1["ld_netvlad"]["recall@n"]["1"]
    )
    assert gain["points"] == pytest.approx(expected, abs=0.01) and len(gain["ci95"]) == 2
    conditions = set(report["rerank_gains"]["ld_netvlad+rerank-sift"]) - {"all"}
    assert conditions and conditions <= set(report["per_condition"])
    assert "Re-ranking gains" in md.read_text()
