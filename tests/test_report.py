import json

import numpy as np
import pytest
from PIL import Image

from semloc.errors import SemlocInputError
from semloc.reporting.report import plot_curves, write_report


def _summary(scale: float, n_queries: int, n_without: int) -> dict:
    return {
        "recall@N": {n: round(min(1.0, scale * (0.5 + 0.025 * n)), 4) for n in range(1, 21)},
        "top1_recall@D": {
            d: round(min(1.0, scale * (0.3 + 0.004 * d)), 4) for d in range(5, 155, 5)
        },
        "n_queries": n_queries,
        "n_without_positive": n_without,
    }


def _result(scale: float) -> dict:
    out = _summary(scale, 30, 2)
    out["radius_m"] = 25.0
    out["per_condition"] = {"sunny": _summary(scale, 18, 0), "night": _summary(scale * 0.5, 12, 2)}
    return out


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    sample = out / "samples" / "matches.png"
    sample.parent.mkdir()
    Image.new("RGB", (8, 8)).save(sample)
    results = {"LD-VL": _result(1.0), "Hybrid-VL": _result(1.2)}
    md = write_report(results, out, "SynthTown test", images={"matches": sample}, notes=["k = 10"])
    return out, md, results


def test_writes_all_files(report):
    out, md, _ = report
    assert md == out / "report.md"
    names = {p.name for p in out.iterdir()}
    assert {"report.md", "report.json", "recall_at_n.png", "top1_recall_at_d.png"} <= names
    assert not [n for n in names if n.endswith(".tmp")]


def test_json_round_trips_the_numbers(report):
    out, _, results = report
    data = json.loads((out / "report.json").read_text())
    assert data["title"] == "SynthTown test" and data["notes"] == ["k = 10"]
    assert data["results"] == json.loads(json.dumps(results))
    assert data["results"]["Hybrid-VL"]["per_condition"]["night"]["recall@N"]["5"] == 0.375
    assert data["plots"] == ["recall_at_n.png", "top1_recall_at_d.png"]


def test_markdown_tables(report):
    out, md, _ = report
    text = md.read_text()
    # the summary table of all queries comes first, before the notes
    assert text.startswith("# SynthTown test\n\n## All queries\n")
    assert text.index("| LD-VL |") < text.index("- k = 10")
    header = "| Method | Recall@1 | Recall@5 | Recall@10 | Top-1 recall@5m | Top-1 recall@25m |"
    assert header in text
    # LD-VL, all queries: R@1 = 0.525, R@5 = 0.625, R@10 = 0.75, top-1@5m = 0.3 + 0.02,
    # top-1@25m = 0.3 + 0.1
    assert "| LD-VL | 0.525 | 0.625 | 0.750 | 0.320 | 0.400 | 30 | 2 |" in text
    # Hybrid-VL, night (scale 0.6): R@1 = 0.315, R@5 = 0.375, R@10 = 0.45, top-1@5m = 0.192,
    # top-1@25m = 0.24
    night = text[text.index("## Condition: night") :]
    assert "| Hybrid-VL | 0.315 | 0.375 | 0.450 | 0.192 | 0.240 | 12 | 2 |" in night
    assert text.index("## All queries") < text.index("## Condition: sunny") < text.index("night")
    assert "![recall_at_n.png](recall_at_n.png)" in text
    assert "![matches](samples/matches.png)" in text


def test_headline_sections_before_the_conditions_and_details_after(tmp_path):
    results = {"LD-VL": _result(1.0)}
    md = write_report(
        results, tmp_path, "t", sections=["## Headline gains"], detail_sections=["## Detail"]
    )
    text = md.read_text()
    order = ["## All queries", "## Headline gains", "## Condition: sunny", "## Detail", "## Plots"]
    assert [text.index(h) for h in order] == sorted(text.index(h) for h in order)


@pytest.mark.parametrize("name", ["recall_at_n.png", "top1_recall_at_d.png"])
def test_pngs_are_real_images(report, name):
    out, _, _ = report
    with Image.open(out / name) as img:
        img.verify()
    with Image.open(out / name) as img:
        assert img.format == "PNG" and img.width > 600 and img.height > 200
        pixels = np.asarray(img.convert("L"))
    assert pixels.std() > 10  # not a blank canvas


def test_missing_values_and_no_positions(tmp_path):
    result = _result(1.0)
    del result["top1_recall@D"]
    for summary in result["per_condition"].values():
        del summary["top1_recall@D"]
    result["recall@N"] = {1: 0.5, 2: 0.75}  # k = 2: no Recall@5 / @10
    md = write_report({"SD-VL": result}, tmp_path, "no GPS")
    assert "| SD-VL | 0.500 | – | – | – | – | 30 | 2 |" in md.read_text()
    assert not (tmp_path / "top1_recall_at_d.png").exists()


def test_plot_curves_accepts_json_keys(tmp_path):
    target = tmp_path / "curve.png"
    plot_curves({"all": {"m": {"1": 0.2, "2.5": 0.4}}}, target, "N", "Recall@N")
    with Image.open(target) as img:
        assert img.format == "PNG"


def test_empty_results_raise(tmp_path):
    with pytest.raises(SemlocInputError, match="no results"):
        write_report({}, tmp_path, "empty")
