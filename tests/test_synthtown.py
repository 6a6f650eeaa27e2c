"""SynthTown: exact labels, determinism, manifests, camera geometry and input errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from semloc.data import palette as P
from semloc.data.synthtown import CAMVID_PALETTE, PRESET_NAMES, generate, save_contact_sheets
from semloc.data.synthtown.conditions import CONDITIONS
from semloc.data.synthtown.frames import SceneCache, plan_traversal
from semloc.data.synthtown.layout import Streets
from semloc.data.synthtown.objects import KIND_CLASS, Kind, ObjectBuilder
from semloc.data.synthtown.presets import (
    PRESETS,
    QUERY_CONDITIONS,
    REFERENCE,
    SOURCE_CITY,
    STREETVIEW,
    get_preset,
)
from semloc.data.synthtown.render import GROUND_ID, SKY_ID, Camera, Scene, render
from semloc.data.synthtown.world import build_world
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError

SIZE = (48, 36)
ALL_TRAVERSALS = [REFERENCE, *QUERY_CONDITIONS, STREETVIEW]


def _digest(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root`` by relative path."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, GeoImageTable]:
    out = tmp_path_factory.mktemp("synthtown") / "tiny"
    return out, generate("tiny", out, seed=0, size=SIZE, progress=False)


def _assert_labels_follow_objects(frame, scene: Scene) -> None:
    """Every pixel's class is the class of what the z-buffer put there."""
    ids, labels = frame.object_ids, frame.labels
    drawn = ids > 0
    np.testing.assert_array_equal(labels[drawn], KIND_CLASS[scene.objects.kind[ids[drawn] - 1]])
    assert (labels[ids == SKY_ID] == P.SKY).all()
    assert np.isin(labels[ids == GROUND_ID], (P.ROAD, P.PAVEMENT)).all()
    assert (ids >= SKY_ID).all()


# ------------------------------------------------------------------ exact labels
def test_known_scene_is_labelled_exactly() -> None:
    """A wall across the street 20 m ahead, a tree in front: rows follow the pinhole model."""
    b = ObjectBuilder()
    b.quad(
        Kind.FACADE,
        (20.0, 30.0),
        (20.0, -30.0),
        0.0,
        6.0,
        (0.9, 0.9, 0.85),
        7.0,
        floor_h=3.0,
        win_w=1.2,
        win_pitch=3.0,
        ground=0,
        texture=0,
        s0=0.0,
        lit=0.3,
    )
    b.sprite(
        Kind.TREE,
        (10.0, 3.0),
        3.0,
        0.0,
        7.0,
        (0.3, 0.5, 0.2),
        11.0,
        species=1,
        crown_z=1.5,
        trunk_w=0.3,
    )
    scene = Scene(
        b.build(), Streets(np.array([-1000.0]), np.array([0.0]), 5.5, 3.5), np.zeros((0, 3))
    )
    cam = Camera(0.0, 0.0, 0.0, height=1.5, width=96, rows=72, fov_deg=70.0, horizon=36.0)
    frame = render(scene, cam, CONDITIONS["overcast"], np.random.default_rng(0))
    _assert_labels_follow_objects(frame, scene)

    f, vh = cam.focal, cam.horizon_row
    rows = np.arange(cam.rows) + 0.5
    # A column right of centre, clear of the tree: sky above the wall, the wall, then ground.
    col = 80
    wall = (rows >= vh - f * (6.0 - 1.5) / 20.0) & (rows < vh + f * 1.5 / 20.0)
    expected = np.where(wall, P.BUILDING, np.where(rows > vh, -1, P.SKY))
    got = frame.labels[:, col].astype(int)
    np.testing.assert_array_equal(got[expected >= 0], expected[expected >= 0])
    assert (frame.object_ids[wall, col] == 1).all()
    assert frame.labels[2, col] == P.SKY and frame.object_ids[2, col] == SKY_ID
    # Ground pixels: road exactly where the floor point is within 5.5 m of the street line.
    ground = frame.object_ids == GROUND_ID
    v, u = np.nonzero(ground)
    depth = f * 1.5 / (v + 0.5 - vh)
    lateral = depth * (u + 0.5 - cam.width / 2) / f
    np.testing.assert_array_equal(frame.labels[ground] == P.ROAD, np.abs(lateral) < 5.5)
    assert frame.labels[cam.rows - 1, cam.width // 2] == P.ROAD
    # The conifer (a cone 3 m wide, 5.5 m tall, 10 m ahead, 3 m left) stands in front of the wall.
    tree = frame.object_ids == 2
    cone_px = 0.5 * (3.0 * f / 10.0) * (5.5 * f / 10.0)
    assert 0.7 * cone_px < tree.sum() < 1.4 * cone_px
    assert (frame.labels[tree] == P.TREE).all()
    assert (frame.depth[tree] < frame.depth[frame.object_ids == 1].min()).all()
    assert abs(np.median(np.nonzero(tree)[1]) - (cam.width / 2 - 3.0 * f / 10.0)) < 2.0


@pytest.mark.parametrize("condition", ["overcast", "sunny", "night", "winter", "long-term"])
def test_city_frames_label_every_pixel_by_its_object(condition: str) -> None:
    preset = get_preset("tiny")
    world = build_world(preset.world, seed=0)
    cache = SceneCache(world, seed=0)
    trav = next(
        t
        for t in preset.traversals()
        if t.name == (condition if condition != "overcast" else REFERENCE)
    )
    for plan in plan_traversal(world, trav, 0, (64, 48), preset.horizon)[::4]:
        scene = cache.scene(plan)
        frame = render(scene, plan.camera, CONDITIONS[plan.condition], np.random.default_rng(1))
        _assert_labels_follow_objects(frame, scene)
        assert len(np.unique(frame.labels)) >= 4
        assert frame.labels[-1, 32] in (P.ROAD, P.CAR, P.BICYCLIST)  # the lane just ahead


# ---------------------------------------------------------------- determinism
@pytest.mark.slow
def test_generation_is_deterministic(tiny, tmp_path: Path) -> None:
    out, _ = tiny
    again = generate("tiny", tmp_path / "again", seed=0, size=SIZE, progress=False)
    first, second = _digest(out), _digest(tmp_path / "again")
    assert first == second
    assert len(again) > 100
    other = generate("tiny", tmp_path / "seed1", seed=1, size=SIZE, progress=False)
    third = _digest(tmp_path / "seed1")
    assert third["manifest.csv"] != first["manifest.csv"]
    images = [k for k in first if k.startswith(f"{REFERENCE}/rgb/")]
    assert sum(first[k] != third.get(k) for k in images) > 0.9 * len(images)
    assert len(other) > 100


def test_rerun_resumes_and_restores_missing_frames(tiny) -> None:
    out, _ = tiny
    before = _digest(out)
    missing = out / "night" / "rgb" / "000003.png"
    missing.unlink()
    generate("tiny", out, seed=0, size=SIZE, progress=False)
    assert _digest(out) == before


# ------------------------------------------------------------------- manifests
def test_manifest_loads_with_all_traversals(tiny) -> None:
    out, table = tiny
    loaded = GeoImageTable.load(out / "manifest.csv")  # checks every image and label file
    assert loaded.traversals == ALL_TRAVERSALS
    df = loaded.df
    assert set(df.loc[df.traversal == REFERENCE, "role"]) == {"database"}
    assert set(df.loc[df.traversal != REFERENCE, "role"]) == {"query"}
    assert {"train", "val", "test"} <= set(df.split)
    assert (df.frame.groupby(df.traversal).apply(lambda f: (np.diff(f) == 1).all())).all()
    assert np.allclose(df[["lat", "lon"]].mean(), (36.72, -4.42), atol=0.02)
    assert df.heading.between(0, 360).all()
    assert len(df) == len(table)
    assert set(df.condition[df.traversal == "night"]) == {"night"}
    source = GeoImageTable.load(out / SOURCE_CITY / "manifest.csv")
    assert source.traversals == [SOURCE_CITY]
    assert set(source.df.role) == {"database"}
    assert np.allclose(source.df[["lat", "lon"]].mean(), (52.2, 0.12), atol=0.02)
    assert {"train", "val"} <= set(source.df.split)


def test_size_is_respected(tiny) -> None:
    out, table = tiny
    for rel in (table.df.path.iloc[0], table.df.label_path.iloc[-1]):
        assert Image.open(out / rel).size == SIZE
    label = Image.open(out / table.df.label_path.iloc[0])
    assert label.mode == "L"
    assert np.asarray(label).max() < P.N_CLASSES


def _horizon(root: Path, table: GeoImageTable) -> float:
    """Median over frames of the topmost image row showing ground, as a fraction of the height."""
    tops = []
    for rel in table.df.label_path:
        labels = np.asarray(Image.open(root / rel))
        ground_rows = np.flatnonzero(np.isin(labels, (P.ROAD, P.PAVEMENT)).any(axis=1))
        tops.append(ground_rows.min() / labels.shape[0])
    return float(np.median(tops))


def test_source_city_has_another_horizon(tiny) -> None:
    out, table = tiny
    main = _horizon(out, table)
    source_root = out / SOURCE_CITY
    source = _horizon(source_root, GeoImageTable.load(source_root / "manifest.csv"))
    assert 0.45 <= main <= 0.6
    assert 0.3 <= source <= 0.42
    assert main - source > 0.1


def test_contact_sheets(tiny, tmp_path: Path) -> None:
    _, table = tiny
    sheets = save_contact_sheets(table, tmp_path)
    assert [p.name for p in sheets] == [f"contact_{t}.png" for t in ALL_TRAVERSALS]
    w, h = Image.open(sheets[0]).size
    assert w > 4 * SIZE[0] and h > 4 * SIZE[1]


# ---------------------------------------------------------------------- errors
def test_unknown_preset_names_the_valid_ones(tmp_path: Path) -> None:
    with pytest.raises(SemlocInputError, match="tiny, small, default"):
        generate("huge", tmp_path / "x")


def test_the_command_lines_preset_names_are_the_presets() -> None:
    assert sorted(PRESET_NAMES) == sorted(PRESETS)


def test_refuses_a_foreign_non_empty_folder(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(SemlocInputError, match="not empty"):
        generate("tiny", tmp_path, size=SIZE, progress=False)
    assert (tmp_path / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize("size", [(8, 8), (2000, 100), ("a", 3), (64,)])
def test_rejects_bad_sizes(tmp_path: Path, size) -> None:
    with pytest.raises(SemlocInputError, match="size"):
        generate("tiny", tmp_path / "x", size=size)


def test_camvid_palette() -> None:
    assert CAMVID_PALETTE.shape == (11, 3) and CAMVID_PALETTE.dtype == np.uint8
    assert tuple(CAMVID_PALETTE[P.ROAD]) == (128, 64, 128)
    assert tuple(CAMVID_PALETTE[P.PAVEMENT]) == (60, 40, 222)
    assert tuple(CAMVID_PALETTE[P.BICYCLIST]) == (0, 128, 192)
    coloured = P.colorize(np.array([[P.SKY, P.VOID]], dtype=np.uint8))
    assert coloured[0, 0].tolist() == [128, 128, 128] and coloured[0, 1].tolist() == [0, 0, 0]
