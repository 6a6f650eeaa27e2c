import numpy as np
import pytest

from semloc.geo import (
    EARTH_RADIUS_M,
    enu_to_wgs84,
    haversine,
    nearest_neighbour,
    pairwise_haversine,
    radius_neighbours,
    utm_to_wgs84,
    wgs84_to_enu,
    wgs84_to_utm,
)


def test_haversine_published_example():
    # Rosetta Code "Haversine formula": BNA (36.12, -86.67) -> LAX (33.94, -118.40)
    # = 2887.2599506 km with R = 6372.8 km. Rescale to our mean radius.
    d = haversine(36.12, -86.67, 33.94, -118.40)
    assert d * 6_372_800.0 / EARTH_RADIUS_M == pytest.approx(2_887_259.95, abs=0.01)


def test_haversine_zero_symmetry_and_antimeridian():
    assert haversine(36.7, -4.4, 36.7, -4.4) == 0.0
    a, b = (51.5, -0.12), (48.85, 2.35)
    assert haversine(*a, *b) == pytest.approx(haversine(*b, *a))
    # 0.001 degree of longitude across the antimeridian on the equator
    across = haversine(0.0, 179.9995, 0.0, -179.9995)
    assert across == pytest.approx(EARTH_RADIUS_M * np.radians(0.001), rel=1e-9)
    assert across < 112.0


def test_pairwise_matches_elementwise():
    rng = np.random.default_rng(0)
    a = np.c_[rng.uniform(-60, 60, 5), rng.uniform(-180, 180, 5)]
    b = np.c_[rng.uniform(-60, 60, 3), rng.uniform(-180, 180, 3)]
    m = pairwise_haversine(a, b)
    assert m.shape == (5, 3)
    assert m[4, 2] == pytest.approx(haversine(a[4, 0], a[4, 1], b[2, 0], b[2, 1]))


def test_utm_against_proj():
    # Reference values computed with PROJ 9 (pyproj, EPSG:4326 -> EPSG:32631 / 32756).
    e, n, zone = wgs84_to_utm(48.8583, 2.2945)
    assert zone == 31
    assert (e, n) == pytest.approx((448251.898, 5411943.794), abs=0.01)
    e, n, zone = wgs84_to_utm(-33.8568, 151.2153)
    assert zone == 56
    assert (e, n) == pytest.approx((334900.570, 6252288.753), abs=0.01)
    lat, lon = utm_to_wgs84(334900.570, 6252288.753, 56, northern=False)
    assert (lat, lon) == pytest.approx((-33.8568, 151.2153), abs=1e-7)


def test_enu_round_trip_and_scale():
    lat0, lon0 = 36.72, -4.42
    enu = wgs84_to_enu([36.73, 36.72], [-4.42, -4.41], lat0, lon0)
    # 0.01 deg north ~ 1110 m, east ~ 893 m at 36.7N: ellipsoid vs sphere differ < 0.5 %
    assert enu[0, 1] == pytest.approx(haversine(36.72, -4.42, 36.73, -4.42), rel=5e-3)
    assert enu[1, 0] == pytest.approx(haversine(36.72, -4.42, 36.72, -4.41), rel=5e-3)
    back = enu_to_wgs84(enu[:, 0], enu[:, 1], lat0, lon0)
    np.testing.assert_allclose(back, [[36.73, -4.42], [36.72, -4.41]], atol=1e-9)


def test_radius_and_nearest_neighbours():
    lat0, lon0 = 36.72, -4.42
    east = np.arange(0, 100, 10.0)  # database every 10 m along a line
    db = enu_to_wgs84(east, np.zeros_like(east), lat0, lon0)
    q = enu_to_wgs84(np.array([23.0, 500.0]), np.zeros(2), lat0, lon0)
    near = radius_neighbours(q, db, radius_m=15.0)
    assert near[0].tolist() == [2, 3, 1]  # 3 m, 7 m, 13 m, sorted by distance
    assert near[1].size == 0
    idx, dist = nearest_neighbour(q, db)
    assert idx.tolist() == [2, 9]
    assert dist[0] == pytest.approx(3.0, abs=0.01)
