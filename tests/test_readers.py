"""Dataset readers: every format on fixtures written in that exact format, plus real VPR sets."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.io
from PIL import Image

from semloc.cli import main
from semloc.data.readers import READERS, detect_format, read_dataset, utm_filename_fields
from semloc.data.readers.common import interpolate_track, list_images
from semloc.data.readers.malaga import read_malaga_downtown, read_malaga_streetview
from semloc.data.readers.robotcar_seasons import (
    camera_centre,
    horizontal_plane,
    quaternion_to_rotation,
    read_pose_file,
    read_robotcar_seasons,
)
from semloc.data.readers.utm_filenames import fields_latlon, read_utm_filenames
from semloc.data.readers.vprbench import read_vprbench
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.geo import haversine

# Wikipedia, "Universal Transverse Mercator coordinate system": the CN Tower at
# 43°38′33.24″N 79°23′13.7″W is in zone 17T at 630084 m E, 4833438 m N.
CN_TOWER = (43 + 38 / 60 + 33.24 / 3600, -(79 + 23 / 60 + 13.7 / 3600))


def _img(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", (4, 3), (120, 60, 30)).save(path)
    return path


# ---------------------------------------------------------------------- common
def test_list_images_sorted_case_insensitive_and_errors(tmp_path):
    for name in ("b.JPG", "a.png", "c.jpeg"):
        _img(tmp_path / "x" / name)
    (tmp_path / "x" / "notes.txt").write_text("not an image")
    assert [p.name for p in list_images(tmp_path / "x")] == ["a.png", "b.JPG", "c.jpeg"]
    (tmp_path / "empty").mkdir()
    with pytest.raises(
        SemlocInputError, match=r"empty: no images found .*\*\.jpg, \*\.jpeg, \*\.png"
    ):
        list_images(tmp_path / "empty")
    with pytest.raises(SemlocInputError, match="nope: image folder not found"):
        list_images(tmp_path / "nope")


def test_interpolate_track_linear_and_outside_nan():
    lat, lon, inside = interpolate_track(
        np.array([10.0, 0.0]), np.array([2.0, 1.0]), np.array([20.0, 10.0]), np.array([2.5, 11, -1])
    )
    assert inside.tolist() == [True, False, False]
    assert lat[0] == pytest.approx(1.25) and lon[0] == pytest.approx(12.5)
    assert np.isnan(lat[1:]).all()


# -------------------------------------------------------------- UTM file names
def test_utm_filename_fields_full_name():
    f = utm_filename_fields(
        "db/@0543256.96@4178906.70@10@S@037.75643@-122.50859@pano7@03@090@010@@@20190101_1230@n@.jpg"
    )
    assert f["utm_east"] == 543256.96 and f["utm_north"] == 4178906.70
    assert f["utm_zone"] == 10 and f["utm_letter"] == "S"
    assert (f["lat"], f["lon"]) == (37.75643, -122.50859)
    assert f["pano_id"] == "pano7" and f["tile_num"] == "03"
    assert f["heading"] == 90.0 and f["pitch"] == 10.0 and np.isnan(f["roll"])
    assert f["timestamp"] == "20190101_1230" and f["note"] == "n"


def test_utm_filename_fields_short_and_bad_names():
    f = utm_filename_fields("@0630084.00@4833438.00@17@T@.jpg")
    assert np.isnan(f["lat"]) and f["pano_id"] == "" and f["timestamp"] == ""
    with pytest.raises(SemlocInputError, match="img_001.jpg: not an '@'-convention"):
        utm_filename_fields("img_001.jpg")
    with pytest.raises(SemlocInputError, match="field 'lat' is not a number"):
        utm_filename_fields("@1@2@17@T@abc@3@.jpg")


def test_utm_conversion_matches_published_point_both_hemispheres():
    name = "@0630084.00@4833438.00@17@T@@@@@@@@@@@.jpg"
    lat, lon = fields_latlon(utm_filename_fields(name), name)
    assert haversine(lat, lon, *CN_TOWER) < 1.0
    # Transverse Mercator is symmetric about the equator: the mirrored point in the
    # southern band G has northing 10,000 km - N and latitude -lat.
    south = f"@0630084.00@{10_000_000 - 4833438:.2f}@17@G@@@.jpg"
    lat_s, lon_s = fields_latlon(utm_filename_fields(south), south)
    assert haversine(lat_s, lon_s, -CN_TOWER[0], CN_TOWER[1]) < 1.0
    # band letter 'S' is a northern band (San Francisco), not "south"
    sf = "@0543256.96@4178906.70@10@S@@@.jpg"
    assert 37.7 < fields_latlon(utm_filename_fields(sf), sf)[0] < 37.8


def test_utm_without_latlon_or_zone_fails_naming_file():
    name = "@0543256.96@4178906.70@seq1@frame3@@.jpg"
    with pytest.raises(SemlocInputError, match=r"@seq1@frame3@@\.jpg: no lat/lon and no valid UTM"):
        fields_latlon(utm_filename_fields(name), name)


def test_read_utm_filenames_flat_and_split_layouts(tmp_path):
    db = "@0543256.96@4178906.70@10@S@037.75643@-122.50859@p@@045@@@@2019@@.jpg"
    q = "@0630084.00@4833438.00@17@T@@@@@@@@@@@.jpg"
    _img(tmp_path / "flat" / "database" / "sub" / db)
    _img(tmp_path / "flat" / "queries" / q)
    t = read_dataset(tmp_path / "flat")
    assert detect_format(tmp_path / "flat") == "utm-filenames"
    row_db, row_q = t.df.iloc[0], t.df.iloc[1]
    assert row_db["path"] == f"database/sub/{db}" and row_db["role"] == "database"
    assert (row_db["lat"], row_db["lon"]) == (37.75643, -122.50859)  # name lat/lon win
    assert row_db["heading"] == 45.0 and row_db["timestamp"] == "2019" and row_db["split"] == ""
    assert row_q["role"] == "query" and row_q["traversal"] == "queries"
    assert haversine(row_q["lat"], row_q["lon"], *CN_TOWER) < 1.0

    _img(tmp_path / "nested" / "images" / "val" / "database" / db)
    _img(tmp_path / "nested" / "images" / "val" / "queries" / q)
    t = read_utm_filenames(tmp_path / "nested", split="val")
    assert set(t.df["split"]) == {"val"}
    assert t.df["path"].iloc[0] == f"images/val/database/{db}"
    with pytest.raises(SemlocInputError, match=r"'database/' and 'queries/' .* images/test/"):
        read_utm_filenames(tmp_path / "nested")


def test_read_utm_filenames_photo_folder(tmp_path):
    db = "@0543256.96@4178906.70@10@S@037.75643@-122.50859@p@@045@@@@2019@@.jpg"
    _img(tmp_path / "walk" / db)
    _img(tmp_path / "walk" / "@0630084.00@4833438.00@17@T@@@@@@@@@@@.jpg")
    assert detect_format(tmp_path / "walk") == "utm-filenames"
    t = read_dataset(tmp_path / "walk")
    assert t.counts() == {"walk": {"database": 2}}
    assert tuple(t.latlon()[0]) == (37.75643, -122.50859)  # in name order, from the name
    assert haversine(*t.latlon()[1], *CN_TOWER) < 1.0  # from its UTM fields
    _img(tmp_path / "walk" / "IMG_0001.jpg")  # a photo without a position in its name
    with pytest.raises(SemlocInputError, match=r"IMG_0001\.jpg: not an '@'-convention file"):
        read_dataset(tmp_path / "walk")


@pytest.mark.parametrize(("lat", "lon"), [("999", "2.0"), ("inf", "2.0"), ("45.0", "-181")])
def test_an_at_name_with_a_position_off_the_globe_is_refused_naming_the_file(tmp_path, lat, lon):
    name = f"@0543256.96@4178906.70@10@S@{lat}@{lon}@@@@@@@@@.jpg"
    _img(tmp_path / "walk" / name)
    needle = rf"walk/{re.escape(name)}: lat/lon: position .* WGS84"
    with pytest.raises(SemlocInputError, match=needle):
        read_dataset(tmp_path / "walk")


# -------------------------------------------------------------------- VPR-Bench
@pytest.mark.parametrize(
    ("name", "count", "query0"),
    [
        ("sped", 607, ["ref/0000.jpg"]),
        ("corridor", 111, ["ref/0000000.jpg", "ref/0000001.jpg", "ref/0000002.jpg"]),
    ],
)
def test_vprbench_real_sets(shared_data, name, count, query0):
    root = shared_data / "vpr" / name
    if not root.is_dir():
        pytest.skip(f"{root} not present")
    t = read_dataset(root)
    assert detect_format(root) == "vprbench"
    assert t.counts() == {"ref": {"database": count}, "query": {"query": count}}
    first_query = t.select(role="query").df["path"].iloc[0]
    assert t.positives[first_query] == query0
    assert not t.has_positions and len(t.positives) == count
    if name == "sped":  # README: "query i matches ref i"
        queries, refs = t.select(role="query").df["path"], t.select(role="database").df["path"]
        assert all(t.positives[q] == [r] for q, r in zip(queries, refs, strict=True))


def _vprbench(root: Path, gt: str, n: int = 3) -> Path:
    for i in range(n):
        _img(root / "query" / f"{i:04d}.jpg")
        _img(root / "ref" / f"{i:04d}.jpg")
    (root / "ground_truth.csv").write_text(gt)
    return root


def test_vprbench_fixture_positives_and_errors(tmp_path):
    t = read_vprbench(_vprbench(tmp_path / "ok", "query_index,positive_ref_indices\n0,0 1\n2,\n"))
    assert t.positives == {"query/0000.jpg": ["ref/0000.jpg", "ref/0001.jpg"],
                           "query/0001.jpg": [], "query/0002.jpg": []}  # fmt: skip
    assert t.df.set_index("path").loc["ref/0002.jpg", "frame"] == 2
    bad = _vprbench(tmp_path / "range", "query_index,positive_ref_indices\n0,0 3\n")
    with pytest.raises(
        SemlocInputError, match=r"ground_truth.csv:2: reference index 3 out of range"
    ):
        read_vprbench(bad)
    bad = _vprbench(tmp_path / "header", "q,p\n0,0\n")
    with pytest.raises(
        SemlocInputError, match="expected the header query_index,positive_ref_indices"
    ):
        read_vprbench(bad)
    (tmp_path / "range" / "ground_truth.csv").unlink()
    with pytest.raises(SemlocInputError, match="ground_truth.csv: ground-truth file not found"):
        read_vprbench(tmp_path / "range")


def test_vprbench_ground_truth_with_a_bom_is_read_and_latin1_is_one_line(tmp_path, capsys):
    gt = "query_index,positive_ref_indices\n0,0 1\n"
    root = _vprbench(tmp_path / "excel", "")
    (root / "ground_truth.csv").write_bytes(b"\xef\xbb\xbf" + gt.encode())  # as Excel saves it
    assert read_vprbench(root).positives["query/0000.jpg"] == ["ref/0000.jpg", "ref/0001.jpg"]
    (root / "ground_truth.csv").write_bytes((gt + "2,2 # café\n").encode("latin-1"))
    assert main(["data", "info", str(root)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "ground_truth.csv: not a readable UTF-8 CSV" in err, err


# ----------------------------------------------------- Malaga Streetview (.mat)
def _streetview(root: Path, db_rad: np.ndarray, q_rad: dict, n_db: int = 3, n_q: int = 2) -> Path:
    for i in range(n_db):
        _img(root / "Database" / f"{i:04d}.jpg")
    for i in range(n_q):
        _img(root / "Query" / f"q{i:03d}.png")
    scipy.io.savemat(root / "Database" / "Database_inRad_Lat_Lon.mat", {"DB": db_rad})
    scipy.io.savemat(root / "Query" / "Query_inRad_Lat_Lon.mat", q_rad)
    return root


def test_malaga_streetview_radians_to_degrees(tmp_path):
    db_deg = np.array([[36.7213, -4.4214], [36.7220, -4.4200], [36.7230, -4.4190]])
    q_deg = np.array([[36.7215, -4.4210], [36.7228, -4.4195]])
    q_vars = {"query_lat": np.radians(q_deg[:, 0:1]), "query_lon": np.radians(q_deg[:, 1:2])}
    root = _streetview(tmp_path / "sv", np.radians(db_deg), q_vars)
    assert detect_format(root) == "malaga-streetview"
    t = read_dataset(root)
    db, q = t.select(role="database"), t.select(role="query")
    np.testing.assert_allclose(db.latlon(), db_deg, atol=1e-12)
    np.testing.assert_allclose(q.latlon(), q_deg, atol=1e-12)
    assert q.df["path"].tolist() == ["Query/q000.png", "Query/q001.png"]
    assert set(db.df["traversal"]) == {"malaga-downtown"} and set(q.df["traversal"]) == {
        "malaga-streetview"
    }


def test_malaga_streetview_errors(tmp_path):
    db = np.radians([[36.72, -4.42], [36.73, -4.41], [36.74, -4.40]])
    root = _streetview(tmp_path / "count", db, {"Q": db}, n_q=2)
    with pytest.raises(
        SemlocInputError, match=r"Query_inRad_Lat_Lon.mat: 3 coordinate rows but 2 images"
    ):
        read_malaga_streetview(root)
    root = _streetview(tmp_path / "deg", np.degrees(db), {"Q": db[:2]})
    with pytest.raises(SemlocInputError, match="looks like degrees"):
        read_malaga_streetview(root)
    assert read_malaga_streetview(root, angle_unit="deg").df["lat"].iloc[0] == pytest.approx(36.72)
    root = _streetview(tmp_path / "vars", db, {"a": db[:2], "b": db[:2]})
    with pytest.raises(
        SemlocInputError, match=r"exactly one numeric n x 2 array .* a \(2, 2\), b \(2, 2\)"
    ):
        read_malaga_streetview(root)


@pytest.mark.skipif(
    importlib.util.find_spec("h5py") is not None, reason="h5py installed: v7.3 files are read"
)
def test_malaga_streetview_v73_needs_h5py(tmp_path):
    one = np.radians([[36.7, -4.4]])
    root = _streetview(tmp_path / "v73", one, {"Q": one}, n_db=1, n_q=1)
    header = b"MATLAB 7.3 MAT-file".ljust(116) + b"\0" * 8 + b"\x00\x02IM"
    (root / "Query" / "Query_inRad_Lat_Lon.mat").write_bytes(header + b"\0" * 384)
    with pytest.raises(SemlocInputError, match=r"v7.3 \(HDF5\) .mat file; install h5py"):
        read_malaga_streetview(root)


# --------------------------------------------------------------- Malaga Downtown
GPS_HEADER = (
    "% Time Lat Lon Alt fix #sats speed dir LocalX LocalY LocalZ rawlog_ID "
    "Geocen_X Geocen_Y Geocen_Z GPS_X GPS_Y GPS_Z GPS_VX GPS_VY GPS_VZ "
    "LocalVX LocalVY LocalVZ SATTime\n"
)


def _gps_line(t: float, lat_deg: float, lon_deg: float, fix: int = 4) -> str:
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    rest = " ".join(["0"] * 13)  # Geocen X/Y/Z, GPS X/Y/Z and VX/VY/VZ, Local VX/VY/VZ
    return f"{t:.6f} {lat:.12f} {lon:.12f} 20.0 {fix} 8 10.0 90.0 0 0 0 1 {rest} {t:.6f}\n"


def test_malaga_downtown_interpolates_and_keeps_every_20th_left(tmp_path):
    root = tmp_path / "malaga-urban-dataset-extract-10"
    fixes = [(100.0, 36.7200, -4.4200), (102.0, 36.7202, -4.4196), (104.0, 36.7210, -4.4196)]
    lines = [_gps_line(*f) for f in fixes] + [_gps_line(103.0, 0.0, 0.0, fix=0)]  # signal lost
    (root / "malaga-urban-dataset-extract-10_all-sensors_GPS.txt").parent.mkdir(parents=True)
    (root / "malaga-urban-dataset-extract-10_all-sensors_GPS.txt").write_text(
        GPS_HEADER + "".join(lines)
    )
    images = root / "malaga-urban-dataset-extract-10_rectified_1024x768_Images"
    times = [99.0] + [100.5 + 0.05 * k for k in range(61)]  # 99.0 is before the GPS log
    for t in times:
        for side in ("left", "right"):
            _img(images / f"img_CAMERA1_{t:.6f}_{side}.jpg")
    _img(root / "Images" / "img_CAMERA1_100.500000_left.jpg")  # raw folder: not preferred
    assert detect_format(root) == "malaga-downtown"
    t = read_dataset(root)
    # kept: 100.5, 101.5, 102.5, 103.5 (every 20th of the 20 fps frames inside the GPS span)
    assert t.df["timestamp"].tolist() == ["100.500000", "101.500000", "102.500000", "103.500000"]
    expected = [(36.72005, -4.4199), (36.72015, -4.4197), (36.7204, -4.4196), (36.7208, -4.4196)]
    np.testing.assert_allclose(t.latlon(), expected, atol=1e-9)
    assert t.df["frame"].tolist() == [0, 1, 2, 3] and set(t.df["role"]) == {"database"}
    assert t.df["path"].iloc[0] == f"{images.name}/img_CAMERA1_100.500000_left.jpg"
    assert len(read_malaga_downtown(root, every=1)) == 61
    with pytest.raises(SemlocInputError, match="every must be a positive integer"):
        read_malaga_downtown(root, every=0)


def test_malaga_downtown_missing_gps(tmp_path):
    _img(tmp_path / "Images" / "img_CAMERA1_1.000000_left.jpg")
    with pytest.raises(SemlocInputError, match=r"expected one \*_all-sensors_GPS.txt"):
        read_malaga_downtown(tmp_path)


# ---------------------------------------------------------------- RobotCar Seasons
def test_pose_conventions_known_rotation(tmp_path):
    # 90 degrees about z: R maps (x, y, z) -> (-y, x, z).
    q = (np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4))
    np.testing.assert_allclose(
        quaternion_to_rotation(q), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12
    )
    # a camera at C = (3, 4, 5) has t = -R C = (4, -3, -5)
    np.testing.assert_allclose(camera_centre(q, (4.0, -3.0, -5.0)), [3, 4, 5], atol=1e-12)
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3] = quaternion_to_rotation(q).T
    cam_to_world[:3, 3] = (7.0, 8.0, 9.0)
    matrix = " ".join(f"{v:.17g}" for v in cam_to_world.ravel())
    poses = tmp_path / "poses.txt"
    poses.write_text(
        f"night/rear/1418000000000001.jpg {matrix}\n"
        f"night/rear/1418000000000002.jpg {q[0]} 0 0 {q[3]} 4 -3 -5\n"
        f"night/left/1418000000000003.jpg {matrix}\n"
    )
    centres = read_pose_file(poses)
    assert set(centres) == {"1418000000000001", "1418000000000002"}  # left camera skipped
    np.testing.assert_allclose(centres["1418000000000001"], [7, 8, 9])
    np.testing.assert_allclose(centres["1418000000000002"], [3, 4, 5], atol=1e-12)
    poses.write_text("night/rear/1.jpg 1 2 3\n")
    with pytest.raises(SemlocInputError, match=r"poses.txt:1: expected 'name' \+ 16 matrix values"):
        read_pose_file(poses)


def test_horizontal_plane_preserves_in_plane_distances():
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-500, 500, (50, 2)), np.zeros(50)]
    tilt = quaternion_to_rotation((0.9, 0.3, -0.2, 0.1))  # arbitrary model axes
    xy = horizontal_plane(plane @ tilt.T + 100.0)
    d_true = np.linalg.norm(plane[:, None, :2] - plane[None, :, :2], axis=-1)
    d_got = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    np.testing.assert_allclose(d_got, d_true, atol=1e-6)


def _robotcar(root: Path) -> dict[str, np.ndarray]:
    centres = {"1417176586000000": (0.0, 0.0, 0.0), "1417176587000000": (0.0, 30.0, 0.0),
               "1417176588000000": (40.0, 30.0, 0.0)}  # fmt: skip
    for ts in centres:
        _img(root / "images" / "overcast-reference" / "rear" / f"{ts}.jpg")
    _img(root / "images" / "overcast-reference" / "left" / "1417176586000001.jpg")
    nvm = ["NVM_V3", "", str(len(centres) + 1)]
    # NVM lines hold the camera centre itself; a 90-degree yaw must not change it
    yaw = "0.7071067811865476 0 0 0.7071067811865476"
    nvm += [
        f"./overcast-reference/rear/{ts}.png 400 {yaw} {x} {y} {z} 0 0"
        for ts, (x, y, z) in centres.items()
    ]
    nvm += ["./overcast-reference/left/1417176586000001.png 400 1 0 0 0 9 9 9 0 0", "", "0", ""]
    (root / "3D-models" / "all-merged").mkdir(parents=True)
    (root / "3D-models" / "all-merged" / "all.nvm").write_text("\n".join(nvm))
    night = {"1418000000000000": (0.0, 10.0, 0.0)}
    nested = root / "images" / "night" / "night" / "rear"  # the layout unzipping leaves
    _img(nested / "1418000000000000.jpg")
    _img(nested / "1418000000000099.jpg")  # pose withheld (a test query)
    rows = [
        f"night/rear/{ts}.jpg 0 -1 0 {x} 1 0 0 {y} 0 0 1 {z} 0 0 0 1"  # [R c; 0 1]
        for ts, (x, y, z) in night.items()
    ]
    (root / "robotcar_v2_train.txt").write_text("\n".join(rows) + "\n")
    _img(root / "images" / "snow" / "rear" / "1419000000000000.jpg")  # no pose at all
    return {**centres, **night}


def test_robotcar_seasons_from_release_poses(tmp_path, caplog):
    root = tmp_path / "RobotCar-Seasons"
    centres = _robotcar(root)
    assert detect_format(root) == "robotcar-seasons"
    t = read_dataset(root)
    assert t.traversals == ["overcast-reference", "night"]  # snow skipped: no pose
    assert "condition 'snow'" in caplog.text
    ref = t.select(traversal="overcast-reference")
    assert set(ref.df["role"]) == {"database"} and ref.df["frame"].tolist() == [0, 1, 2]
    night = t.select(traversal="night")
    assert night.df["path"].tolist() == ["images/night/night/rear/1418000000000000.jpg"]
    assert night.df["role"].tolist() == ["query"] and night.df["timestamp"].tolist() == [
        "1418000000000000"
    ]
    latlon = t.latlon()
    keys = t.df["timestamp"].tolist()
    for i in range(len(keys)):
        for j in range(len(keys)):
            d_model = np.linalg.norm(np.subtract(centres[keys[i]], centres[keys[j]]))
            d_geo = haversine(*latlon[i], *latlon[j])
            # ellipsoidal ENU frame vs the metrics' spherical haversine: < 0.5 % apart
            assert d_geo == pytest.approx(d_model, rel=5e-3)
    assert np.abs(latlon.mean(axis=0) - (51.7520, -1.2577)).max() < 0.01  # around Oxford
    with pytest.raises(SemlocInputError, match="condition 'snow' has a position"):
        read_robotcar_seasons(root, conditions=["overcast-reference", "snow"])


def test_robotcar_seasons_from_ins_csv(tmp_path):
    root = tmp_path / "rc"
    _img(root / "images" / "overcast-reference" / "rear" / "1000000.jpg")
    _img(root / "images" / "overcast-reference" / "rear" / "3000000.jpg")
    _img(root / "images" / "dusk" / "rear" / "2500000.jpg")
    ins = {}
    for cond in ("overcast-reference", "dusk"):
        ins[cond] = tmp_path / f"{cond}_ins.csv"
        ins[cond].write_text(
            "timestamp,ins_status,latitude,longitude,altitude,northing,easting\n"
            "0,INS_SOLUTION_GOOD,51.70,-1.20,60,0,0\n"
            "4000000,INS_SOLUTION_GOOD,51.74,-1.24,60,0,0\n"
        )
    t = read_robotcar_seasons(root, ins_files=ins)
    np.testing.assert_allclose(t.latlon(), [[51.71, -1.21], [51.73, -1.23], [51.725, -1.225]])
    with pytest.raises(SemlocInputError, match="no INS/GPS csv for condition 'dusk'"):
        read_robotcar_seasons(root, ins_files={"overcast-reference": ins["overcast-reference"]})


def test_robotcar_seasons_without_pose_files(tmp_path):
    _img(tmp_path / "images" / "overcast-reference" / "rear" / "1.jpg")
    with pytest.raises(SemlocInputError, match="no pose file found"):
        read_robotcar_seasons(tmp_path)


# ------------------------------------------------------------ CSV and SynthTown
def _manifest(tmp_path: Path, rows: list[dict], name: str = "list.csv") -> Path:
    for r in rows:
        if not Path(r["path"]).is_absolute():
            _img(tmp_path / r["path"])
    pd.DataFrame(rows).to_csv(tmp_path / name, index=False)
    return tmp_path / name


ROWS = [
    {"path": "a/0.jpg", "lat": 36.72, "lon": -4.42, "traversal": "day", "role": "database"},
    {"path": "a/1.jpg", "lat": 36.73, "lon": -4.41, "traversal": "day", "role": "database"},
    {"path": "b/0.png", "lat": 36.72, "lon": -4.42, "traversal": "night", "role": "query"},
]


def test_csv_manifest_relative_absolute_and_root(tmp_path):
    absolute = _img(tmp_path / "elsewhere" / "x.jpg")
    rows = ROWS + [{**ROWS[2], "path": str(absolute)}]
    csv = _manifest(tmp_path / "data", rows)
    assert detect_format(csv) == "csv"
    t = read_dataset(csv)
    assert t.root == csv.parent and t.resolve(t.df["path"].iloc[3]) == absolute
    assert t.df["frame"].tolist() == [0, 1, 0, 1] and t.df["condition"].iloc[2] == "night"
    moved = tmp_path / "lists" / "moved.csv"
    moved.parent.mkdir()
    moved.write_text(csv.read_text())
    assert read_dataset(moved, format="csv", root=csv.parent).root == csv.parent
    with pytest.raises(SemlocInputError, match="a/0.jpg"):
        read_dataset(moved, format="csv")  # paths relative to the CSV's folder: not found


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"lat": np.nan}, r"lat or lon missing \(NaN\) in rows 1"),
        ({"lat": 95.0}, r"coordinates out of range .* in rows 1"),
        ({"path": "a/0.jpg"}, r"duplicate path 'a/0.jpg' in rows 0, 1"),
        (
            {"role": "reference"},
            r"field 'role' must be one of database\|query; got \['reference'\]",
        ),
        ({"path": "a/missing.jpg"}, r"path file not found: .*a/missing.jpg"),
    ],
)
def test_csv_manifest_validation_errors(tmp_path, change, message):
    rows = [dict(r) for r in ROWS]
    csv = _manifest(tmp_path, rows)
    df = pd.read_csv(csv)
    for k, v in change.items():
        df.loc[1, k] = v
    df.to_csv(csv, index=False)
    with pytest.raises(SemlocInputError, match=message) as err:
        read_dataset(csv)
    assert str(csv) in str(err.value)


def test_csv_manifest_missing_column_and_file(tmp_path):
    csv = _manifest(tmp_path, [{k: v for k, v in r.items() if k != "lon"} for r in ROWS])
    with pytest.raises(SemlocInputError, match=r"list.csv: missing column\(s\) lon"):
        read_dataset(csv)
    with pytest.raises(SemlocInputError, match="nope.csv: dataset folder not found"):
        read_dataset(tmp_path / "nope.csv")


def test_synthtown_manifest_with_positives(tmp_path):
    _manifest(tmp_path, ROWS)
    table = GeoImageTable.from_records(ROWS, root=tmp_path, positives={"b/0.png": ["a/0.jpg"]})
    table.save(tmp_path / "manifest.csv")
    assert detect_format(tmp_path) == "synthtown"
    t = read_dataset(tmp_path)
    assert t.positives == {"b/0.png": ["a/0.jpg"]} and len(t) == 3
    assert json.loads((tmp_path / "positives.json").read_text()) == t.positives


# --------------------------------------------------------------------- registry
def test_registry_names_and_errors(tmp_path):
    assert set(READERS) == {"synthtown", "csv", "utm-filenames", "vprbench", "malaga-streetview",
                            "malaga-downtown", "robotcar-seasons", "camvid", "pittsburgh", "msls",
                            "gsv-cities", "paired-folders", "exif-gps"}  # fmt: skip
    with pytest.raises(SemlocInputError, match=r"missing: dataset folder not found"):
        read_dataset(tmp_path / "missing")
    (tmp_path / "junk").mkdir()
    with pytest.raises(SemlocInputError, match=r"junk: cannot detect .* robotcar-seasons"):
        read_dataset(tmp_path / "junk")
    with pytest.raises(
        SemlocInputError, match=r"unknown dataset format 'kitti'; accepted formats: synthtown"
    ):
        read_dataset(tmp_path / "junk", format="kitti")
    (tmp_path / "junk" / "database").mkdir()
    (tmp_path / "junk" / "queries").mkdir()
    with pytest.raises(SemlocInputError, match=r"junk/database: no images found"):
        read_dataset(tmp_path / "junk", format="utm_filenames")  # "_" accepted for "-"
