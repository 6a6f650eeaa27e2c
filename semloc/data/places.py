"""Place classes for the GSV-Cities training recipe: batches of P places x K images.

MixVPR, BoQ and their kin train on *place classes*: every batch holds ``P`` places and
``K`` images of each, and a pair loss (multi-similarity,
:func:`~semloc.training.losses.multi_similarity_loss`) pulls the images of a place
together and pushes the others apart, mining its pairs inside the batch. semloc cuts its
places from the geographic training section of the route (:mod:`semloc.data.splits`),
so the recipe never sees a val or test image.

"The same place" is decided by distance along the route: every row's position along the
route (:func:`~semloc.data.splits.route_positions`) is compared with place centres set
every ``spacing_m`` metres; a place holds the rows within ``radius_m`` of its centre,
of every traversal and role (the same place in other conditions is what the loss
learns). ``spacing_m > 2 radius_m`` is required, so two neighbouring places never share
an image and a gap of ``spacing_m - 2 radius_m`` metres of route lies unused between
them. Where the route comes back to a place, positions along it differ but the ground
does not, so a place with an image within half that gap (on the ground) of an image of
an earlier place is dropped: no two places are the same spot. Places with fewer than
``K`` images are dropped too.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np
import torch
from numpy.typing import ArrayLike
from torch.utils.data import Dataset, Sampler

from semloc.errors import SemlocInputError
from semloc.geo import radius_neighbours


def cut_places(
    positions: ArrayLike,
    latlon: ArrayLike,
    radius_m: float,
    spacing_m: float,
    min_images: int,
) -> list[np.ndarray]:
    """Row indices of each place (see the module docstring), in route order.

    ``positions`` ``(n,)`` are the rows' metres along the route, ``latlon`` ``(n, 2)``
    their positions on the ground.
    """
    s = np.asarray(positions, dtype=np.float64)
    ground = np.asarray(latlon, dtype=np.float64).reshape(-1, 2)
    if not 0 < 2 * radius_m < spacing_m:
        raise SemlocInputError(
            f"place_spacing_m {spacing_m:g} must exceed twice place_radius_m {radius_m:g} "
            "(> 0), so that neighbouring places share no image"
        )
    if len(s) != len(ground):
        raise SemlocInputError(f"{len(s)} route positions for {len(ground)} rows")
    if not len(s):
        return []
    centres = np.arange(s.min() + radius_m, s.max() + spacing_m, spacing_m)
    near = radius_neighbours(ground, ground, (spacing_m - 2 * radius_m) / 2, sort=False)
    places: list[np.ndarray] = []
    taken = np.zeros(len(s), dtype=bool)  # rows of kept places and rows near them
    for centre in centres:
        rows = np.flatnonzero(np.abs(s - centre) <= radius_m)
        if len(rows) < min_images or taken[rows].any():
            continue
        places.append(rows)
        for row in rows:
            taken[near[row]] = True
    return places


class PlaceBatchSampler(Sampler[list[int]]):
    """Batches of ``places_per_batch`` places x ``images_per_place`` images (row indices,
    place by place), every place once an epoch, the last incomplete batch left out.

    Each epoch shuffles the places and draws each place's images without replacement
    from a generator seeded with ``seed``: successive epochs differ, and a fit is
    reproducible from its seed.
    """

    def __init__(
        self,
        places: Sequence[np.ndarray],
        places_per_batch: int,
        images_per_place: int,
        seed: int = 0,
    ) -> None:
        if len(places) < places_per_batch:
            raise SemlocInputError(
                f"{len(places)} training places with at least {images_per_place} images, "
                f"fewer than data.places_per_batch={places_per_batch}: lower it, or "
                "data.place_spacing_m / data.images_per_place, or raise data.place_radius_m"
            )
        if any(len(p) < images_per_place for p in places):
            raise SemlocInputError(f"every place needs at least {images_per_place} images")
        self.places = [np.asarray(p, dtype=np.int64) for p in places]
        self.places_per_batch, self.images_per_place = places_per_batch, images_per_place
        self._rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self.places) // self.places_per_batch

    def __iter__(self) -> Iterator[list[int]]:
        order = self._rng.permutation(len(self.places))
        for b in range(len(self)):
            batch: list[int] = []
            for place in order[b * self.places_per_batch : (b + 1) * self.places_per_batch]:
                rows = self.places[place]
                batch += self._rng.choice(rows, self.images_per_place, replace=False).tolist()
            yield batch


class PlaceLabelled(Dataset):
    """A dataset's samples with ``"place"``: the place (class) of each row, -1 for rows
    in no place (the batch sampler never draws them)."""

    def __init__(self, data: Dataset, places: Sequence[np.ndarray], n_rows: int) -> None:
        self.data = data
        self.labels = np.full(n_rows, -1, dtype=np.int64)
        for label, rows in enumerate(places):
            self.labels[rows] = label

    def __len__(self) -> int:
        return len(self.labels)

    def __getitem__(self, index: int) -> dict:
        sample = dict(self.data[index])
        sample["place"] = torch.tensor(self.labels[index])
        return sample
