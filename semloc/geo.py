"""Geodesy for localization: great-circle distances, local metric frames, UTM, radius search.

All positions are WGS84 degrees. Distances are metres on the mean-radius sphere
(haversine, as in thesis Section 4.1); the spherical error is < 0.5 % which is far
below the 25 m evaluation threshold.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from semloc.errors import SemlocInputError

POSITION_RANGE = "finite WGS84 degrees, lat in [-90, 90] and lon in [-180, 180]"
"""What a position must be, wherever one enters (tables, map rows, EXIF, file names)."""
EARTH_RADIUS_M = 6_371_008.8  # IUGG mean radius
WGS84_A = 6_378_137.0
WGS84_F = 1 / 298.257223563
WGS84_E2 = WGS84_F * (2 - WGS84_F)
UTM_K0 = 0.9996


def invalid_positions(lat: ArrayLike, lon: ArrayLike) -> NDArray[np.bool_]:
    """Element-wise: True where ``(lat, lon)`` is not a position (:data:`POSITION_RANGE`):
    NaN, infinite or out of range. The one position check of semloc: the table's contract
    (which lets a dataset without GPS have NaN positions throughout), a localizer's map
    rows and every reader that makes positions (EXIF, ``@``-names) refuse what it marks."""
    lat, lon = np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180)
    return ~ok


def check_position(lat: float, lon: float, where: str) -> tuple[float, float]:
    """``(lat, lon)`` as floats, or a one-line error naming ``where`` (a file) unless it is
    a position (:func:`invalid_positions`)."""
    if invalid_positions(lat, lon):
        raise SemlocInputError(f"{where}: position ({lat}, {lon}): expected {POSITION_RANGE}")
    return float(lat), float(lon)


def haversine(lat1: ArrayLike, lon1: ArrayLike, lat2: ArrayLike, lon2: ArrayLike) -> NDArray:
    """Element-wise (broadcasting) haversine distance in metres between degree coordinates."""
    p1, l1, p2, l2 = (np.radians(np.asarray(a, dtype=np.float64)) for a in (lat1, lon1, lat2, lon2))
    a = np.sin((p2 - p1) / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin((l2 - l1) / 2) ** 2
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))


def pairwise_haversine(latlon_a: ArrayLike, latlon_b: ArrayLike) -> NDArray:
    """(n, m) matrix of haversine distances in metres between rows of two (n, 2)/(m, 2) arrays."""
    a = np.asarray(latlon_a, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(latlon_b, dtype=np.float64).reshape(-1, 2)
    return haversine(a[:, None, 0], a[:, None, 1], b[None, :, 0], b[None, :, 1])


def _ecef(lat: NDArray, lon: NDArray, h: NDArray) -> NDArray:
    p, lam = np.radians(lat), np.radians(lon)
    n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(p) ** 2)
    return np.stack(
        [
            (n + h) * np.cos(p) * np.cos(lam),
            (n + h) * np.cos(p) * np.sin(lam),
            (n * (1 - WGS84_E2) + h) * np.sin(p),
        ],
        axis=-1,
    )


def _enu_rotation(lat0: float, lon0: float) -> NDArray:
    p, lam = np.radians(lat0), np.radians(lon0)
    return np.array(
        [
            [-np.sin(lam), np.cos(lam), 0.0],
            [-np.sin(p) * np.cos(lam), -np.sin(p) * np.sin(lam), np.cos(p)],
            [np.cos(p) * np.cos(lam), np.cos(p) * np.sin(lam), np.sin(p)],
        ]
    )


def wgs84_to_enu(lat: ArrayLike, lon: ArrayLike, lat0: float, lon0: float) -> NDArray:
    """East/north metres (n, 2) of points relative to the origin (lat0, lon0), on the ellipsoid."""
    lat, lon = np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)
    d = _ecef(lat, lon, np.zeros_like(lat)) - _ecef(np.array(lat0), np.array(lon0), np.array(0.0))
    enu = d @ _enu_rotation(lat0, lon0).T
    return enu[..., :2]


def enu_to_wgs84(east: ArrayLike, north: ArrayLike, lat0: float, lon0: float) -> NDArray:
    """Inverse of :func:`wgs84_to_enu` for points on the ellipsoid surface: (n, 2) lat/lon degrees.

    Solved by three fixed-point refinements (sub-millimetre within tens of km).
    """
    east, north = np.asarray(east, dtype=np.float64), np.asarray(north, dtype=np.float64)
    m_per_deg_lat = (
        np.pi
        / 180
        * WGS84_A
        * (1 - WGS84_E2)
        / (1 - WGS84_E2 * np.sin(np.radians(lat0)) ** 2) ** 1.5
    )
    m_per_deg_lon = (
        np.pi
        / 180
        * WGS84_A
        * np.cos(np.radians(lat0))
        / np.sqrt(1 - WGS84_E2 * np.sin(np.radians(lat0)) ** 2)
    )
    lat = lat0 + north / m_per_deg_lat
    lon = lon0 + east / m_per_deg_lon
    for _ in range(3):
        got = wgs84_to_enu(lat, lon, lat0, lon0)
        lat = lat + (north - got[..., 1]) / m_per_deg_lat
        lon = lon + (east - got[..., 0]) / m_per_deg_lon
    return np.stack([lat, lon], axis=-1)


def utm_zone(lon: float) -> int:
    """Standard 6-degree UTM zone number (1..60) of a longitude (no Norway/Svalbard exceptions)."""
    return int((np.floor((lon + 180) / 6) % 60) + 1)


def _utm_central_meridian(zone: int) -> float:
    return (zone - 1) * 6 - 180 + 3


def wgs84_to_utm(
    lat: ArrayLike, lon: ArrayLike, zone: int | None = None
) -> tuple[NDArray, NDArray, int]:
    """Transverse Mercator projection (Snyder 1987, eqs. 8-9..8-10): easting, northing, zone.

    Northing has the 10,000 km false northing in the southern hemisphere. Accurate
    to millimetres within a zone. ``zone`` defaults to the zone of the first point.
    """
    lat = np.asarray(lat, dtype=np.float64)
    lon = np.asarray(lon, dtype=np.float64)
    if zone is None:
        zone = utm_zone(float(np.ravel(lon)[0]))
    e2 = WGS84_E2
    ep2 = e2 / (1 - e2)
    phi = np.radians(lat)
    lam = np.radians(lon - _utm_central_meridian(zone))
    n = WGS84_A / np.sqrt(1 - e2 * np.sin(phi) ** 2)
    t = np.tan(phi) ** 2
    c = ep2 * np.cos(phi) ** 2
    a = np.cos(phi) * lam
    m = WGS84_A * (
        (1 - e2 / 4 - 3 * e2**2 / 64 - 5 * e2**3 / 256) * phi
        - (3 * e2 / 8 + 3 * e2**2 / 32 + 45 * e2**3 / 1024) * np.sin(2 * phi)
        + (15 * e2**2 / 256 + 45 * e2**3 / 1024) * np.sin(4 * phi)
        - (35 * e2**3 / 3072) * np.sin(6 * phi)
    )
    easting = 500_000.0 + UTM_K0 * n * (
        a + (1 - t + c) * a**3 / 6 + (5 - 18 * t + t**2 + 72 * c - 58 * ep2) * a**5 / 120
    )
    northing = UTM_K0 * (
        m
        + n
        * np.tan(phi)
        * (
            a**2 / 2
            + (5 - t + 9 * c + 4 * c**2) * a**4 / 24
            + (61 - 58 * t + t**2 + 600 * c - 330 * ep2) * a**6 / 720
        )
    )
    northing = np.where(lat < 0, northing + 10_000_000.0, northing)
    return easting, northing, zone


def utm_to_wgs84(
    easting: ArrayLike, northing: ArrayLike, zone: int, northern: bool = True
) -> tuple[NDArray, NDArray]:
    """Inverse transverse Mercator (Snyder 1987, eqs. 8-12..8-25): lat, lon in degrees."""
    e2 = WGS84_E2
    ep2 = e2 / (1 - e2)
    x = np.asarray(easting, dtype=np.float64) - 500_000.0
    y = np.asarray(northing, dtype=np.float64) - (0.0 if northern else 10_000_000.0)
    m = y / UTM_K0
    mu = m / (WGS84_A * (1 - e2 / 4 - 3 * e2**2 / 64 - 5 * e2**3 / 256))
    e1 = (1 - np.sqrt(1 - e2)) / (1 + np.sqrt(1 - e2))
    phi1 = (
        mu
        + (3 * e1 / 2 - 27 * e1**3 / 32) * np.sin(2 * mu)
        + (21 * e1**2 / 16 - 55 * e1**4 / 32) * np.sin(4 * mu)
        + (151 * e1**3 / 96) * np.sin(6 * mu)
        + (1097 * e1**4 / 512) * np.sin(8 * mu)
    )
    n1 = WGS84_A / np.sqrt(1 - e2 * np.sin(phi1) ** 2)
    t1 = np.tan(phi1) ** 2
    c1 = ep2 * np.cos(phi1) ** 2
    r1 = WGS84_A * (1 - e2) / (1 - e2 * np.sin(phi1) ** 2) ** 1.5
    d = x / (n1 * UTM_K0)
    lat = phi1 - (n1 * np.tan(phi1) / r1) * (
        d**2 / 2
        - (5 + 3 * t1 + 10 * c1 - 4 * c1**2 - 9 * ep2) * d**4 / 24
        + (61 + 90 * t1 + 298 * c1 + 45 * t1**2 - 252 * ep2 - 3 * c1**2) * d**6 / 720
    )
    lon = (
        d
        - (1 + 2 * t1 + c1) * d**3 / 6
        + (5 - 2 * c1 + 28 * t1 - 3 * c1**2 + 8 * ep2 + 24 * t1**2) * d**5 / 120
    ) / np.cos(phi1)
    return np.degrees(lat), _utm_central_meridian(zone) + np.degrees(lon)


def radius_neighbours(
    query_latlon: ArrayLike, database_latlon: ArrayLike, radius_m: float, sort: bool = True
) -> list[NDArray]:
    """For each query, the indices of database points within ``radius_m`` metres (haversine).

    Uses a ball tree on the sphere, so memory stays O(n + m) for large maps.
    With ``sort`` the indices of each query are ordered by increasing distance.
    """
    from sklearn.neighbors import BallTree

    q = np.radians(np.asarray(query_latlon, dtype=np.float64).reshape(-1, 2))
    db = np.radians(np.asarray(database_latlon, dtype=np.float64).reshape(-1, 2))
    if len(db) == 0:
        return [np.empty(0, dtype=np.int64) for _ in range(len(q))]
    tree = BallTree(db, metric="haversine")
    idx = tree.query_radius(q, r=radius_m / EARTH_RADIUS_M, sort_results=sort, return_distance=sort)
    if sort:
        idx = idx[0]
    return [np.asarray(i, dtype=np.int64) for i in idx]


def nearest_neighbour(
    query_latlon: ArrayLike, database_latlon: ArrayLike
) -> tuple[NDArray, NDArray]:
    """Index and haversine distance (m) of the nearest database point of each query (Eq. 3.2)."""
    from sklearn.neighbors import BallTree

    q = np.radians(np.asarray(query_latlon, dtype=np.float64).reshape(-1, 2))
    db = np.radians(np.asarray(database_latlon, dtype=np.float64).reshape(-1, 2))
    dist, idx = BallTree(db, metric="haversine").query(q, k=1)
    return idx[:, 0].astype(np.int64), dist[:, 0] * EARTH_RADIUS_M
