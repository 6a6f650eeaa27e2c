"""Readers of the formats VPR users already have: NetVLAD dbStruct .mat (Pittsburgh, Tokyo),
MSLS, GSV-Cities, paired query/ref folders and EXIF geo-tagged photos. Each is tested on
tiny fixture files written in the published format."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from PIL import ExifTags, Image
from PIL.TiffImagePlugin import IFDRational

from semloc.cli import main
from semloc.data.readers import READERS, detect_format, read_dataset
from semloc.data.readers.exif_gps import exif_position, read_exif_gps
from semloc.data.readers.gsv_cities import read_gsv_cities
from semloc.data.readers.msls import read_msls
from semloc.data.readers.paired_folders import read_paired_folders
from semloc.data.readers.pittsburgh import parse_utm_zone, read_db_struct, read_pittsburgh
from semloc.errors import SemlocInputError
from semloc.geo import haversine

# Wikipedia, "Universal Transverse Mercator coordinate system": the CN Tower at
# 43°38'33.24"N 79°23'13.7"W is in zone 17T at 630084 m E, 4833438 m N.
CN_TOWER_UTM = (630084.0, 4833438.0)
CN_TOWER = (43 + 38 / 60 + 33.24 / 3600, -(79 + 23 / 60 + 13.7 / 3600))


def test_new_formats_registered():
    assert {"pittsburgh", "msls", "gsv-cities", "paired-folders", "exif-gps"} <= set(READERS)


def _img(path: Path, **save) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", (8, 8), (90, 120, 30)).save(path, **save)
    return path


# ------------------------------------------------------------ NetVLAD dbStruct
def _cell(names: list[str]) -> np.ndarray:
    cell = np.empty((len(names), 1), dtype=object)  # MATLAB's N x 1 cellstr
    cell[:, 0] = names
    return cell


def _db_struct(mat: Path, db: list[str], q: list[str], utm_db, utm_q, **extra) -> Path:
    struct = {
        "whichSet": "test",
        "dbImage": _cell(db),
        "utmDb": np.asarray(utm_db, dtype=np.float64),
        "qImage": _cell(q),
        "utmQ": np.asarray(utm_q, dtype=np.float64),
        "numImages": float(len(db)),
        "numQueries": float(len(q)),
        "posDistThr": 25.0,
        "posDistSqThr": 625.0,
        "nonTrivPosDistSqThr": 100.0,
    }
    struct.update(extra)
    mat.parent.mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(mat, {"dbStruct": struct})
    return mat


@pytest.fixture
def pitts(tmp_path) -> Path:
    """pytorch-NetVlad layout: <root>/datasets/pitts30k_test.mat, <root>/000/, queries_real/."""
    root = tmp_path / "Pittsburgh"
    db = ["000/000000_pitch1_yaw1.jpg", "000/000000_pitch1_yaw2.jpg", "000/000001_pitch1_yaw1.jpg"]
    q = ["000/000000_pitch1_yaw1.jpg", "000/000007_pitch2_yaw3.jpg"]
    for name in db:
        _img(root / name)
    for name in q:
        _img(root / "queries_real" / name)
    east, north = CN_TOWER_UTM
    utm_db = [[east, east + 10, 500000.0], [north, north, 0.0]]
    utm_q = [[east, 500000.0], [north, 0.0]]
    _db_struct(root / "datasets" / "pitts30k_test.mat", db, q, utm_db, utm_q)
    return root


def test_pittsburgh_db_struct_utm_to_latlon(pitts):
    mat = pitts / "datasets" / "pitts30k_test.mat"
    assert detect_format(pitts) == detect_format(mat) == "pittsburgh"
    table = read_dataset(pitts)
    assert table.source == str(mat) and table.root == pitts
    assert table.counts() == {
        "database": {"database": 3, "splits": {"test/database": 3}},  # whichSet 'test'
        "query": {"query": 2, "splits": {"test/query": 2}},
    }
    assert table.paths()[3:] == [
        "queries_real/000/000000_pitch1_yaw1.jpg",
        "queries_real/000/000007_pitch2_yaw3.jpg",
    ]
    latlon = table.latlon()
    assert haversine(*latlon[0], *CN_TOWER) < 1.0  # published point within 1 m
    assert haversine(*latlon[3], *CN_TOWER) < 1.0
    # on zone 17's central meridian (81 W) at northing 0: the equator, exactly
    assert latlon[2] == pytest.approx([0.0, -81.0], abs=1e-9)
    assert haversine(*latlon[0], *latlon[1]) == pytest.approx(10.0, abs=0.1)  # 10 m east
    assert read_db_struct(mat).pos_dist_thr == 25.0
    assert read_dataset(mat).paths() == table.paths()  # the .mat itself: root = datasets/..


def test_tokyo_zone_and_netvlad_matlab_folders(tmp_path):
    root = tmp_path / "tokyo"
    _img(root / "images" / "03814" / "381421_000.jpg")
    _img(root / "query" / "00001.jpg")
    utm = [[500000.0], [3950000.0]]
    _db_struct(root / "tokyo247.mat", ["03814/381421_000.jpg"], ["00001.jpg"], utm, utm)
    assert detect_format(root) == "pittsburgh"
    table = read_pittsburgh(root, utm_zone="54S")
    assert table.paths() == ["images/03814/381421_000.jpg", "query/00001.jpg"]
    lat, lon = table.latlon()[0]
    assert lon == pytest.approx(141.0, abs=1e-9)  # zone 54's central meridian: 6*54 - 183
    assert 35.6 < lat < 35.7  # 3950 km north of the equator
    assert parse_utm_zone("17t") == (17, True) and parse_utm_zone("54H") == (54, False)
    with pytest.raises(SemlocInputError, match=r"utm_zone '17': expected a zone number"):
        read_pittsburgh(root, utm_zone="17")


def test_pittsburgh_corrupted_inputs(pitts, tmp_path):
    bad = tmp_path / "bad"
    _db_struct(bad / "pitts30k_val.mat", ["a.jpg"], ["b.jpg"], [[1.0], [2.0]], [[1.0], [2.0]])
    scipy.io.savemat(bad / "pitts250k_test.mat", {"dbStruct": {"dbImage": _cell(["a.jpg"])}})
    with pytest.raises(SemlocInputError, match=r"pitts250k_test\.mat: dbStruct lacks field\(s\) "):
        read_pittsburgh(bad)  # split="test" picks the one *_test.mat of the folder
    with pytest.raises(SemlocInputError, match=r"expected one pitts.*found pitts250k_test.mat, pi"):
        read_pittsburgh(bad, split="train")
    wrong = _db_struct(
        bad / "w" / "pitts30k_test.mat", ["a.jpg", "b.jpg"], ["c.jpg"], [[1.0], [2.0]], [[1], [2]]
    )
    with pytest.raises(SemlocInputError, match=r"pitts30k_test\.mat: dbStruct field 'utmDb': "):
        read_db_struct(wrong)
    count = _db_struct(
        bad / "n" / "pitts.mat", ["a.jpg"], ["c.jpg"], [[1], [2]], [[1], [2]], numImages=5.0
    )
    with pytest.raises(SemlocInputError, match=r"pitts\.mat: dbStruct field 'numImages' is 5 but"):
        read_db_struct(count)
    junk = bad / "j" / "pitts30k_train.mat"
    junk.parent.mkdir()
    junk.write_bytes(b"not a MATLAB file at all")
    with pytest.raises(SemlocInputError, match=r"pitts30k_train\.mat: not a readable MATLAB"):
        read_pittsburgh(junk)
    (pitts / "queries_real" / "000" / "000007_pitch2_yaw3.jpg").unlink()
    with pytest.raises(SemlocInputError, match=r"file not found: .*000007_pitch2_yaw3\.jpg"):
        read_pittsburgh(pitts)


# ----------------------------------------------------------------------- MSLS
RAW_HEADER = ",key,lon,lat,ca,captured_at,pano\n"
POST_HEADER = ",key,easting,northing,night,control_panel,view_direction,unique_cluster\n"


def _msls_role(folder: Path, raw_rows: list[str], post_rows: list[str]) -> None:
    folder.mkdir(parents=True)
    (folder / "raw.csv").write_text(RAW_HEADER + "".join(f"{r}\n" for r in raw_rows))
    (folder / "postprocessed.csv").write_text(POST_HEADER + "".join(f"{r}\n" for r in post_rows))
    for row in post_rows:
        _img(folder / "images" / f"{row.split(',')[1]}.jpg")


@pytest.fixture
def msls(tmp_path) -> Path:
    city = tmp_path / "msls" / "train_val" / "boston"
    _msls_role(
        city / "database",
        [  # raw.csv in another order than postprocessed.csv: joined on key
            "0,dbB,-71.0601,42.3602,180.25,1456000001000,False",
            "1,dbA,-71.0600,42.3601,90.5,1456000000000,False",
            "2,dbP,-71.0602,42.3603,,1456000002000,True",
        ],
        [
            "0,dbA,330000,4690000,False,False,Forward,1",
            "1,dbB,330001,4690001,False,False,Sideways,2",
            "2,dbP,330002,4690002,False,False,Forward,3",
        ],  # fmt: skip
    )
    _msls_role(
        city / "query",
        ["0,qN,-71.0600,42.3601,270,1556000000000,False"],
        ["0,qN,330000,4690000,True,False,Forward,1"],
    )
    other = tmp_path / "msls" / "train_val" / "sf"
    _msls_role(other / "database", ["0,s1,-122.4,37.8,0,1,False"], ["0,s1,0,0,False,False,F,1"])
    _msls_role(other / "query", ["0,s2,-122.4,37.8,0,2,False"], ["0,s2,0,0,False,False,F,1"])
    return tmp_path / "msls"


def test_msls_raw_positions_conditions_and_cities(msls):
    assert detect_format(msls) == detect_format(msls / "train_val") == "msls"
    assert detect_format(msls / "train_val" / "boston") == "msls"
    table = read_dataset(msls, cities=["boston"])
    assert table.counts() == {"boston-database": {"database": 2}, "boston-query": {"query": 1}}
    df = table.df
    assert df["path"].tolist() == [
        "train_val/boston/database/images/dbA.jpg",  # postprocessed.csv order; panorama dropped
        "train_val/boston/database/images/dbB.jpg",
        "train_val/boston/query/images/qN.jpg",
    ]
    assert table.latlon()[0].tolist() == [42.3601, -71.06]
    assert df["heading"].tolist() == [90.5, 180.25, 270.0]
    assert df["timestamp"].tolist() == ["1456000000000", "1456000001000", "1556000000000"]
    assert df["condition"].tolist() == ["day", "day", "night"]
    assert len(read_dataset(msls)) == 5  # both cities
    with_panos = read_msls(msls / "train_val" / "boston", keep_panoramas=True)
    assert with_panos.paths()[2] == "database/images/dbP.jpg"  # a city folder as the root
    assert np.isnan(with_panos.df["heading"].iloc[2])  # empty ca


def test_msls_corrupted_inputs(msls):
    with pytest.raises(SemlocInputError, match=r"msls: cities \['rome'\] not found; available: bo"):
        read_msls(msls, cities="rome")
    raw = msls / "train_val" / "sf" / "query" / "raw.csv"
    raw.write_text(RAW_HEADER + "0,s2,-122.4,north,0,2,False\n")
    with pytest.raises(
        SemlocInputError, match=r"query/raw\.csv:2: field 'lat' is not a number: 'n"
    ):
        read_msls(msls)
    raw.write_text(RAW_HEADER + "0,other,-122.4,37.8,0,2,False\n")
    with pytest.raises(SemlocInputError, match=r"query/raw\.csv: no row for key 's2' of postpro"):
        read_msls(msls)
    raw.write_text(",key,lat\n0,s2,37.8\n")
    with pytest.raises(SemlocInputError, match=r"raw\.csv: missing column\(s\) lon, ca, captured"):
        read_msls(msls)


# ----------------------------------------------------------------- GSV-Cities
GSV_HEADER = "place_id,year,month,northdeg,city_id,lat,lon,panoid\n"
GSV_ROWS = [  # place 0 seen three times (two in 2012-03: CSV order decides), place 1 once
    "0,2015,6,94,London,51.5074,-0.1278,panoA",
    "0,2012,3,90,London,51.50741,-0.12781,panoB",
    "0,2012,3,271,London,51.50742,-0.12782,panoC",
    "1,2019,11,5,London,51.52,-0.1,panoD",
]


def _gsv_name(row: str) -> str:
    place, year, month, north, city, lat, lon, pano = row.split(",")
    return (
        f"{city}_{int(place):07d}_{year}_{int(month):02d}_{int(north):03d}_{lat}_{lon}_{pano}.jpg"
    )


@pytest.fixture
def gsv(tmp_path) -> Path:
    root = tmp_path / "gsv-cities"
    (root / "Dataframes").mkdir(parents=True)
    (root / "Dataframes" / "London.csv").write_text(GSV_HEADER + "\n".join(GSV_ROWS) + "\n")
    for row in GSV_ROWS:
        _img(root / "Images" / "London" / _gsv_name(row))
    return root


def test_gsv_cities_places_earliest_image_is_database(gsv):
    assert detect_format(gsv) == "gsv-cities"
    table = read_dataset(gsv)
    df = table.df
    assert (
        df["path"].iloc[0] == "Images/London/London_0000000_2012_03_090_51.50741_-0.12781_panoB.jpg"
    )
    assert df["role"].tolist() == ["database", "query", "query", "database"]
    assert df["place_id"].tolist() == [0, 0, 0, 1]
    assert df["timestamp"].tolist() == ["2012-03", "2012-03", "2015-06", "2019-11"]
    assert df["heading"].tolist() == [90.0, 271.0, 94.0, 5.0]
    assert set(df["traversal"]) == {"London"}
    assert table.latlon()[3].tolist() == [51.52, -0.1]


def test_gsv_cities_corrupted_inputs(gsv):
    csv = gsv / "Dataframes" / "London.csv"
    csv.write_text(GSV_HEADER + "0,2015,13,94,London,51.5,-0.1,p\n")
    with pytest.raises(
        SemlocInputError, match=r"London\.csv:2: field 'month' must be 1\.\.12, got"
    ):
        read_gsv_cities(gsv)
    csv.write_text(GSV_HEADER + "x,2015,6,94,London,51.5,-0.1,p\n")
    with pytest.raises(SemlocInputError, match=r"London\.csv:2: field 'place_id' is not an integ"):
        read_gsv_cities(gsv)
    csv.write_text(GSV_HEADER + GSV_ROWS[0].replace("panoA", "gone") + "\n")
    with pytest.raises(SemlocInputError, match=r"path file not found: .*_51\.5074_-0\.1278_gone"):
        read_gsv_cities(gsv)


# -------------------------------------------------------------- paired folders
def _paired(root: Path, queries: list[str], refs: list[str]) -> Path:
    for name in queries:
        _img(root / "query" / name)
    for name in refs:
        _img(root / "ref" / name)
    return root


def test_paired_folders_positives_with_tolerance(tmp_path):
    names = [f"{i:04d}.png" for i in range(5)]
    root = _paired(tmp_path / "nordland", names, names)
    assert detect_format(root) == "paired-folders"
    table = read_dataset(root, tolerance=1)
    assert table.counts() == {"ref": {"database": 5}, "query": {"query": 5}}
    assert not table.has_positions
    assert table.positives is not None
    assert table.positives["query/0000.png"] == ["ref/0000.png", "ref/0001.png"]
    assert table.positives["query/0002.png"] == ["ref/0001.png", "ref/0002.png", "ref/0003.png"]
    assert read_paired_folders(root).positives["query/0004.png"] == ["ref/0004.png"]
    (root / "ground_truth.csv").write_text("query_index,positive_ref_indices\n0,0\n")
    assert detect_format(root) == "vprbench"  # with a ground-truth file it is VPR-Bench


def test_paired_folders_mismatches(tmp_path):
    root = _paired(tmp_path / "p", ["q_01.jpg", "q_02.jpg"], ["db_01.jpg", "db_02.jpg"])
    with pytest.raises(SemlocInputError, match=r"p: query/q_01\.jpg has no same-named reference"):
        read_paired_folders(root)
    table = read_paired_folders(root, match="order")
    assert table.positives == {
        "query/q_01.jpg": ["ref/db_01.jpg"],
        "query/q_02.jpg": ["ref/db_02.jpg"],
    }
    _img(root / "ref" / "db_03.jpg")
    with pytest.raises(SemlocInputError, match=r"p: query/ holds 2 images but ref/ holds 3"):
        read_paired_folders(root, match="order")
    with pytest.raises(SemlocInputError, match=r"tolerance must be an integer >= 0"):
        read_paired_folders(root, tolerance=-1)


# ---------------------------------------------------------------- EXIF photos
def _dms(degrees: int, minutes: int, tenths_of_seconds: int) -> tuple:
    return (IFDRational(degrees), IFDRational(minutes), IFDRational(tenths_of_seconds, 10))


def gps_exif(lat: tuple, lat_ref: str, lon: tuple, lon_ref: str, tags: dict | None = None):
    """EXIF data with a GPSInfo IFD of these DMS positions (see :func:`_dms`) and a capture time,
    as a phone writes it (also used by tests/test_map_build.py)."""
    exif = Image.Exif()
    exif[ExifTags.IFD.GPSInfo] = {
        ExifTags.GPS.GPSLatitudeRef: lat_ref,
        ExifTags.GPS.GPSLatitude: lat,
        ExifTags.GPS.GPSLongitudeRef: lon_ref,
        ExifTags.GPS.GPSLongitude: lon,
        **(tags or {}),
    }
    exif.get_ifd(ExifTags.IFD.Exif)[ExifTags.Base.DateTimeOriginal] = "2024:05:01 09:30:00"
    return exif


def _geo_jpeg(
    path: Path, lat: tuple, lat_ref: str, lon: tuple, lon_ref: str, tags: dict | None = None
) -> Path:
    return _img(path, exif=gps_exif(lat, lat_ref, lon, lon_ref, tags))


def test_exif_gps_positions_heading_and_time(tmp_path):
    folder = tmp_path / "phone"
    direction = {ExifTags.GPS.GPSImgDirectionRef: "T", ExifTags.GPS.GPSImgDirection: 245.5}
    eiffel = folder / "IMG_0001.jpg"  # 48°51'29.6"N 2°17'40.2"E
    _geo_jpeg(eiffel, _dms(48, 51, 296), "N", _dms(2, 17, 402), "E", direction)
    # Christ the Redeemer, 22°57'06.0"S 43°12'38.0"W: south and west are negative
    _geo_jpeg(folder / "IMG_0002.jpg", _dms(22, 57, 60), "S", _dms(43, 12, 380), "W")
    assert exif_position(eiffel) == pytest.approx((48.858222, 2.294500), abs=1e-6)
    assert detect_format(folder) == "exif-gps"
    table = read_dataset(folder, role="query")
    assert table.counts() == {"phone": {"query": 2}}
    assert table.latlon()[1] == pytest.approx([-22.951667, -43.210556], abs=1e-6)
    assert table.df["heading"].iloc[0] == pytest.approx(245.5)
    assert np.isnan(table.df["heading"].iloc[1])
    assert table.df["timestamp"].tolist() == ["2024:05:01 09:30:00"] * 2


def test_exif_gps_missing_and_malformed_tags(tmp_path):
    folder = tmp_path / "mixed"
    _geo_jpeg(folder / "a.jpg", _dms(48, 51, 296), "N", _dms(2, 17, 402), "E")
    plain = _img(folder / "b.jpg")
    assert exif_position(plain) is None
    with pytest.raises(SemlocInputError, match=r"mixed/b\.jpg: no EXIF GPS position .*skip_with"):
        read_exif_gps(folder)
    assert read_exif_gps(folder, skip_without_gps=True).paths() == ["a.jpg"]
    bad = _geo_jpeg(tmp_path / "bad.jpg", _dms(48, 51, 296), "X", _dms(2, 17, 402), "E")
    with pytest.raises(SemlocInputError, match=r"bad\.jpg: EXIF GPSLatitude .* expected three"):
        exif_position(bad)
    no_ref = _geo_jpeg(tmp_path / "no_ref.jpg", _dms(48, 51, 296), "", _dms(2, 17, 402), "E")
    with pytest.raises(
        SemlocInputError, match=r"no_ref\.jpg: EXIF GPSLatitude .* GPSLatitudeRef ''"
    ):
        exif_position(no_ref)  # no hemisphere: refused, not guessed
    with pytest.raises(SemlocInputError, match=r"role must be one of database\|query, got 'map'"):
        read_exif_gps(folder, role="map")


@pytest.mark.parametrize(
    ("lat", "lon", "needle"),
    [
        (_dms(48, 75, 0), _dms(2, 17, 402), "EXIF GPSLatitude"),  # 75 minutes
        (_dms(48, 51, 750), _dms(2, 17, 402), "EXIF GPSLatitude"),  # 75 seconds
        (_dms(48, 51, 600), _dms(2, 17, 402), "EXIF GPSLatitude"),  # 60 seconds
        (_dms(91, 0, 0), _dms(2, 17, 402), "EXIF GPSLatitude"),
        (_dms(48, 51, 296), _dms(181, 0, 0), "EXIF GPSLongitude"),
        (_dms(90, 0, 300), _dms(2, 17, 402), "EXIF GPS: position (90.00833"),  # 90°0'30"
    ],
)
def test_exif_gps_parts_out_of_range_are_one_line_naming_the_file(
    lat, lon, needle, tmp_path, capsys
):
    photo = _geo_jpeg(tmp_path / "phone" / "IMG_0001.jpg", lat, "N", lon, "E")
    assert main(["data", "info", str(photo.parent), "--format", "exif-gps"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{photo}: {needle}" in err, err
    assert "expected" in err


# ------------------------------------------------------------------------ CLI
def test_data_info_reports_detected_format(tmp_path, capsys):
    root = _paired(tmp_path / "pairs", ["0.png", "1.png"], ["0.png", "1.png"])
    assert main(["data", "info", str(root), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "paired-folders"
    assert info["traversals"] == {"ref": {"database": 2}, "query": {"query": 2}}
