"""Place classes along the route: P places x K images a batch, from the training section."""

import numpy as np
import pytest

from semloc.data.datamodule import GeoDataModule
from semloc.data.places import PlaceBatchSampler, cut_places
from semloc.errors import SemlocInputError
from semloc.geo import pairwise_haversine

METRE = 1 / 111_195  # degrees of latitude per metre (haversine's Earth radius)


def _straight(n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` images one metre apart along a meridian: positions and lat/lon."""
    positions = np.arange(n, dtype=float)
    return positions, np.stack([positions * METRE, np.zeros(n)], axis=1)


def test_places_are_cut_by_distance_along_the_route():
    positions, latlon = _straight(30)
    # centres at 2, 8, 14, 20, 26 m; a place holds the images within 2 m of its centre
    places = cut_places(positions, latlon, radius_m=2, spacing_m=6, min_images=3)
    assert [p.tolist() for p in places] == [
        [0, 1, 2, 3, 4],
        [6, 7, 8, 9, 10],
        [12, 13, 14, 15, 16],
        [18, 19, 20, 21, 22],
        [24, 25, 26, 27, 28],
    ]
    # neighbouring places share no image, and 2 m of route (rows 5, 11, ...) lie between
    rows = np.concatenate(places)
    assert len(rows) == len(set(rows.tolist()))


def test_places_with_too_few_images_are_dropped():
    positions, latlon = _straight(30)
    keep = np.ones(30, dtype=bool)
    keep[[7, 8, 9]] = False  # the second place keeps 2 of its 5 images
    places = cut_places(positions[keep], latlon[keep], radius_m=2, spacing_m=6, min_images=3)
    assert len(places) == 4 and all(len(p) == 5 for p in places)


def test_a_place_the_route_comes_back_to_is_one_place():
    positions, latlon = _straight(12)
    # the route turns round: metres 12..23 along it retrace metres 11..0 on the ground
    back = np.arange(12, 24, dtype=float)
    places = cut_places(
        np.concatenate([positions, back]),
        np.concatenate([latlon, latlon[::-1]]),
        radius_m=2,
        spacing_m=6,
        min_images=3,
    )
    assert [p.tolist() for p in places] == [[0, 1, 2, 3, 4], [6, 7, 8, 9, 10]]


def test_spacing_must_keep_neighbours_apart():
    positions, latlon = _straight(10)
    with pytest.raises(SemlocInputError, match="must exceed twice place_radius_m"):
        cut_places(positions, latlon, radius_m=3, spacing_m=6, min_images=2)


def test_batches_hold_p_places_of_k_images_each():
    places = [np.arange(i * 10, i * 10 + 5) for i in range(5)]
    sampler = PlaceBatchSampler(places, places_per_batch=2, images_per_place=3, seed=0)
    assert len(sampler) == 2  # 5 places // 2, the last one left out
    epochs = [list(sampler) for _ in range(2)]
    for batches in epochs:
        seen = set()
        for batch in batches:
            assert len(batch) == 6
            groups = [batch[:3], batch[3:]]
            owners = [{r // 10 for r in group} for group in groups]
            assert all(len(o) == 1 for o in owners) and owners[0] != owners[1]
            assert all(len(set(g)) == 3 for g in groups)  # drawn without replacement
            seen |= owners[0] | owners[1]
        assert len(seen) == 4
    assert epochs[0] != epochs[1]  # every epoch draws anew
    with pytest.raises(SemlocInputError, match="fewer than data.places_per_batch=6"):
        PlaceBatchSampler(places, places_per_batch=6, images_per_place=3)


def test_the_datamodule_serves_places_of_the_training_section(synthtown_tiny):
    dm = GeoDataModule(
        str(synthtown_tiny), resplit=True, split_gap_m=10, image_size=(32, 48),
        train_on="places", places_per_batch=2, images_per_place=3,
        place_radius_m=2.5, place_spacing_m=7,
    )  # fmt: skip
    dm.setup("fit")
    assert dm.place_table is not None and len(dm.places) >= 2
    assert set(dm.place_table.column("split")) == {"train"}
    assert len(set(dm.place_table.column("role"))) == 2  # database and query images
    batch = next(iter(dm.train_dataloader()))
    assert batch["image"].shape == (6, 3, 32, 48)
    labels = batch["place"].tolist()
    assert labels[:3] == [labels[0]] * 3 and labels[3:] == [labels[3]] * 3
    assert labels[0] != labels[3]
    # the images of one place lie within the place's span; other places' images farther
    latlon = dm.place_table.latlon()
    rows = batch["index"].numpy()
    span = pairwise_haversine(latlon[rows[:3]], latlon[rows[:3]]).max()
    apart = pairwise_haversine(latlon[rows[:3]], latlon[rows[3:]]).min()
    assert span < 15 and apart > 1
    assert dm.loader_roles("val") == ["database", "queries"]  # validation as with tuples
