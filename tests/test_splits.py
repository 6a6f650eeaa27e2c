import numpy as np
import pytest

from semloc.data.splits import assign_geographic_splits, split_summary
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.geo import enu_to_wgs84, pairwise_haversine

LAT0, LON0 = 36.72, -4.42


def _u_route_table(leg_gap: float = 40.0) -> GeoImageTable:
    """A U-shaped route: 600 m east, ``leg_gap`` m north, 600 m back west."""
    leg = np.arange(0, 600, 2.0)
    east = np.concatenate([leg, np.full(int(leg_gap / 2), 600.0), leg[::-1]])
    north = np.concatenate(
        [np.zeros_like(leg), np.arange(0, leg_gap, 2.0), np.full_like(leg, leg_gap)]
    )
    db = enu_to_wgs84(east, north, LAT0, LON0)
    q = enu_to_wgs84(east[::3] + 0.7, north[::3] + 1.0, LAT0, LON0)
    recs = [
        {"path": f"ref/{i}.png", "traversal": "ref", "role": "database", "lat": a, "lon": b}
        for i, (a, b) in enumerate(db)
    ] + [
        {"path": f"night/{i}.png", "traversal": "night", "role": "query", "lat": a, "lon": b}
        for i, (a, b) in enumerate(q)
    ]
    return GeoImageTable.from_records(recs)


@pytest.mark.parametrize("variant", [0, 1, 2])
@pytest.mark.parametrize("gap_m", [25.0, 70.0])
def test_no_cross_split_neighbours_within_gap(variant, gap_m):
    # the route's legs are 40 m apart: also where it doubles back, no neighbour within the gap
    t = assign_geographic_splits(
        _u_route_table(leg_gap=40.0 if gap_m < 40 else 100.0), gap_m=gap_m, variant=variant
    )
    df = t.df
    for a, b in [("test", "train"), ("test", "val"), ("val", "train")]:
        d = pairwise_haversine(t.latlon()[df["split"] == a], t.latlon()[df["split"] == b])
        assert d.min() >= gap_m, (a, b, d.min())
    summary = split_summary(t)
    for split in ("train", "val", "test"):
        assert summary[split]["database"] > 30 and summary[split]["query"] > 10


def test_variants_differ_and_places_share_splits():
    t0 = assign_geographic_splits(_u_route_table(), variant=0)
    t1 = assign_geographic_splits(_u_route_table(), variant=1)
    assert (t0.df["split"] != t1.df["split"]).mean() > 0.3
    # a query and its nearest database image share the split (unless one is in the gap)
    df = t0.df
    q, db = df[df.role == "query"], df[df.role == "database"]
    nearest = pairwise_haversine(q[["lat", "lon"]], db[["lat", "lon"]]).argmin(axis=1)
    both = (q["split"].to_numpy() != "") & (db["split"].to_numpy()[nearest] != "")
    assert (q["split"].to_numpy()[both] == db["split"].to_numpy()[nearest][both]).all()


def test_gap_wider_than_the_street_empties_a_split():
    # legs 40 m apart, 70 m gap: facing sections are all within the gap of each other
    with pytest.raises(SemlocInputError, match=r"split '(train|val)' is empty after the 70 m"):
        for variant in range(3):
            assign_geographic_splits(_u_route_table(leg_gap=40.0), gap_m=70.0, variant=variant)


def test_too_short_route_and_no_positions():
    t = _u_route_table().subset(slice(0, 30))
    with pytest.raises(SemlocInputError, match="too short"):
        assign_geographic_splits(t, gap_m=25.0)
    recs = [
        {"path": "q.png", "traversal": "q", "role": "query"},
        {"path": "d.png", "traversal": "d", "role": "database"},
    ]
    nogps = GeoImageTable.from_records(recs, positives={"q.png": ["d.png"]})
    with pytest.raises(SemlocInputError, match="need lat/lon"):
        assign_geographic_splits(nogps)


def test_the_thesis_cut_makes_thirds_of_the_reference_images():
    # a straight street photographed densely for 300 m (1 m apart), then sparsely (6 m)
    east = np.concatenate([np.arange(0, 300, 1.0), np.arange(300, 900, 6.0)])
    latlon = enu_to_wgs84(east, np.zeros_like(east), LAT0, LON0)
    table = GeoImageTable.from_records(
        {"path": f"ref/{i}.png", "traversal": "ref", "role": "database", "lat": a, "lon": b}
        for i, (a, b) in enumerate(latlon)
    )
    by_images = assign_geographic_splits(table, gap_m=0.0, by="images").df["split"]
    counts = by_images.value_counts()
    assert counts.max() - counts.min() <= 1  # thirds of the 400 images
    by_length = assign_geographic_splits(table, gap_m=0.0).df["split"].value_counts()
    assert by_length.max() >= 290  # the dense 300 m are one third of the length
    with pytest.raises(SemlocInputError, match="split by 'metres'"):
        assign_geographic_splits(table, by="metres")
