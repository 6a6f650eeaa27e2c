import numpy as np
import pandas as pd
import pytest
from PIL import Image

from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError


def _records(n=4):
    return [
        {
            "path": f"t/{i}.png",
            "traversal": "ref",
            "role": "database",
            "lat": 36.7 + i * 1e-4,
            "lon": -4.4,
        }
        for i in range(n)
    ] + [{"path": "q/0.png", "traversal": "night", "role": "query", "lat": 36.7, "lon": -4.4}]


def test_defaults_filled_and_counts():
    t = GeoImageTable.from_records(_records())
    assert t.df["frame"].tolist() == [0, 1, 2, 3, 0]
    assert t.df["condition"].tolist()[-1] == "night"
    assert t.counts() == {"ref": {"database": 4}, "night": {"query": 1}}
    assert t.select(role="query").df["path"].tolist() == ["q/0.png"]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"role": "reference"}, "field 'role' must be one of database|query"),
        ({"lat": float("nan")}, "lat or lon missing (NaN) in rows 0"),
        ({"lat": 91.0}, "coordinates out of range"),
        ({"path": "t/1.png"}, "duplicate path 't/1.png' in rows 0, 1"),
        ({"split": "holdout"}, "field 'split' must be train|val|test"),
    ],
)
def test_validation_errors_name_the_rows(change, message):
    recs = _records()
    recs[0].update(change)
    with pytest.raises(SemlocInputError, match="manifest.csv") as err:
        GeoImageTable.from_records(recs, source="manifest.csv")
    assert message in str(err.value)


def test_empty_and_no_ground_truth():
    with pytest.raises(SemlocInputError, match="empty table"):
        GeoImageTable(pd.DataFrame(columns=["path", "traversal", "role"]))
    recs = [dict(r, lat=np.nan, lon=np.nan) for r in _records()]
    with pytest.raises(SemlocInputError, match="no ground truth"):
        GeoImageTable.from_records(recs)
    t = GeoImageTable.from_records(recs, positives={"q/0.png": ["t/0.png"]})
    assert not t.has_positions
    queries = t.select(role="query")  # the query subset keeps its ground truth
    assert queries.positives == {"q/0.png": ["t/0.png"]}
    assert t.select(role="database").positives == {}
    with pytest.raises(SemlocInputError, match="unknown database image 'nope'"):
        GeoImageTable.from_records(recs, positives={"q/0.png": ["nope"]})


def test_save_load_round_trip_and_missing_file(tmp_path):
    for r in _records():
        (tmp_path / r["path"]).parent.mkdir(exist_ok=True)
        Image.new("RGB", (4, 3)).save(tmp_path / r["path"])
    t = GeoImageTable.from_records(_records(), root=tmp_path)
    t.save(tmp_path / "manifest.csv")
    back = GeoImageTable.load(tmp_path)
    pd.testing.assert_frame_equal(back.df, t.df)
    (tmp_path / "t/2.png").unlink()
    with pytest.raises(SemlocInputError, match=r"path file not found: .*t/2.png \(rows 2\)"):
        GeoImageTable.load(tmp_path / "manifest.csv")


def test_nan_coordinates_in_manifest_file(tmp_path):
    (tmp_path / "manifest.csv").write_text(
        "path,traversal,role,lat,lon\na.png,ref,database,36.7,-4.4\nb.png,ref,query,,-4.4\n"
    )
    with pytest.raises(
        SemlocInputError, match=r"manifest.csv: lat or lon missing \(NaN\) in rows 1"
    ):
        GeoImageTable.load(tmp_path, check_files=False)
