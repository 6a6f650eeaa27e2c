"""Selecting pseudo-labelled training images and taking them out of evaluation (Section 3.2).

The thesis picked about 150 of the best-segmented images per RobotCar Seasons
traversal as weakly supervised training labels (*Segmented-1*, for *Retrained-1*)
and excluded them from their traversals' query sets. :func:`select_pseudo_labels`
does the same with the outputs of :func:`semloc.weak.predict.predict_masks`:

* candidates: query images (never database images) with predicted labels, of the
  chosen traversals, whose labels show at least ``min_coverage`` classes;
* ranking: mean max-probability, then class coverage;
* spread along the route: greedy picks in rank order, each at least
  ``min_separation`` from the ones already taken, so that the set is not
  ``per_traversal`` neighbouring frames of one good street;
* a seeded random 75 % / 25 % train / val split of the picks.

**Exclusion is recorded by removal**: the localization table written beside the
training set holds every input row except the picks, so no evaluation, whatever
split it selects (and even when splits are assigned again later), can see a
training image. ``selected.csv`` records what was taken.

Layout of ``out``::

    selection.json               the parameters
    manifest.csv                 training set: ``label_path`` = pseudo labels (absolute),
                                 ``split`` = train | val, ``origin`` = pseudo,
                                 ``source_split`` = the image's split in the dataset
    selected.csv                 path, traversal, frame, source_split, split and statistics
    localization/manifest.csv    the dataset without the picks (``label_path``: the
                                 dataset's own labels), readable by ``read_dataset``
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from semloc.data.splits import along_track_distance
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.geo import haversine
from semloc.io import write_text_atomic
from semloc.weak._common import (
    LOCALIZATION_DIR,
    load_predicted,
    localization_table,
    prepare_output,
    pseudo_training_set,
    query_rows,
    random_split,
    refuse_same_folder,
    table_id,
)
from semloc.weak.predict import CONFIDENCE_FILE, read_confidence

ECHO = "selection.json"
SELECTED_FILE = "selected.csv"
RECORD_COLUMNS = ("path", "traversal", "frame", "source_split", "split")


def spread_picks(
    ranked: np.ndarray, positions: np.ndarray, n: int, min_separation: float
) -> np.ndarray:
    """Up to ``n`` rows of ``ranked`` (best first), each ``min_separation`` from earlier picks.

    ``positions`` are (k, 2) lat/lon degrees (haversine metres) or (k, 1) frame
    indices (distance in frames), indexed like the rows in ``ranked``.
    """
    free = np.ones(len(positions), dtype=bool)
    picks: list[int] = []
    for row in ranked:
        if len(picks) == n:
            break
        if not free[row]:
            continue
        picks.append(int(row))
        if positions.shape[1] == 2:
            dist = haversine(positions[row, 0], positions[row, 1], positions[:, 0], positions[:, 1])
        else:
            dist = np.abs(positions[:, 0] - positions[row, 0])
        free &= dist >= min_separation
    return np.array(picks, dtype=np.int64)


def _route_span(rows: pd.DataFrame, gps: bool) -> float:
    """Along-track length (metres) of a traversal in frame order, or its frame range."""
    rows = rows.sort_values("frame")
    if gps:
        return float(along_track_distance(rows[["lat", "lon"]].to_numpy(np.float64))[-1])
    return float(rows["frame"].max() - rows["frame"].min())


def _candidates(
    table: GeoImageTable,
    confidence: pd.DataFrame,
    traversals: list[str] | None,
    min_coverage: int,
) -> pd.DataFrame:
    """Query rows with predicted labels, statistics and enough classes (index: table row)."""
    wanted = query_rows(table, traversals) & (table.column("label_path") != "")
    stats = confidence.drop(columns=["traversal", "role", "frame"]).set_index("path")
    rows = table.df[wanted].join(stats, on="path", how="inner")
    rows = rows[rows["coverage"] >= min_coverage]
    if rows.empty:
        raise SemlocInputError(
            f"{table.source}: no query image with predicted labels covers {min_coverage} "
            "classes (an under-trained teacher? train it longer or lower "
            "segmentation.min_classes)"
        )
    return rows


def select_pseudo_labels(
    predicted: GeoImageTable | str | Path,
    out: str | Path,
    confidence_csv: str | Path | None = None,
    per_traversal: int = 150,
    min_coverage: int = 4,
    min_separation: float | None = None,
    traversals: Iterable[str] | None = None,
    train_fraction: float = 0.75,
    seed: int = 0,
) -> tuple[GeoImageTable, GeoImageTable]:
    """Pick the best pseudo-labelled query images per traversal (thesis Section 3.2).

    Args:
        predicted: the output folder (or manifest, or table) of ``predict_masks``.
        out: output folder (layout in the module docstring), e.g.
            ``runs/weak/synthtown/retrain1``.
        confidence_csv: the statistics; ``<predicted>/confidence.csv`` by default.
        per_traversal: images to pick per query traversal (fewer where too few qualify).
        min_coverage: least number of classes (each on >= 1 % of the pixels) a picked
            label map must show.
        min_separation: least distance between two picks of a traversal, in metres
            (frames for a table without positions); default: the traversal's route
            length / (2 ``per_traversal``).
        traversals: query traversals to pick from (default: all; the thesis left out
            the night traversals).
        train_fraction: fraction of the picks in the training split, the rest val.
        seed: seed of the train/val split.

    Returns ``(training_set, localization_table)``; the picks are absent from the
    localization table (see the module docstring).
    """
    out = Path(out)
    table = load_predicted(predicted)
    if table.root is not None:
        refuse_same_folder(out, table.root)
    if per_traversal < 1:
        raise SemlocInputError(f"per_traversal must be at least 1, got {per_traversal}")
    if confidence_csv is None:
        if table.root is None:
            raise SemlocInputError(f"{table.source}: pass confidence_csv (table has no folder)")
        confidence_csv = table.root / CONFIDENCE_FILE
    traversals = None if traversals is None else list(traversals)
    candidates = _candidates(table, read_confidence(confidence_csv), traversals, min_coverage)
    gps = table.has_positions
    picked: list[int] = []
    for name, rows in candidates.groupby("traversal", sort=False):
        separation = min_separation
        if separation is None:
            route = table.select(traversal=name).df
            separation = _route_span(route, gps) / (2 * per_traversal)
        ranked = np.lexsort((-rows["coverage"].to_numpy(), -rows["mean_max_prob"].to_numpy()))
        positions = rows[["lat", "lon"]] if gps else rows[["frame"]]
        chosen = spread_picks(ranked, positions.to_numpy(np.float64), per_traversal, separation)
        picked.extend(rows.index[chosen])
    picked.sort()
    echo = {
        "predicted": table_id(table),
        "confidence_csv": str(Path(confidence_csv).resolve()),
        "per_traversal": per_traversal,
        "min_coverage": min_coverage,
        "min_separation": min_separation,
        "traversals": traversals,
        "train_fraction": train_fraction,
        "seed": seed,
    }
    prepare_output(out, ECHO, echo)
    splits = random_split(len(picked), train_fraction, seed)
    picks = table.subset(picked)
    training = pseudo_training_set(picks, picks.absolute("label_path"), splits, out)
    localization = localization_table(table, picked, out / LOCALIZATION_DIR)
    record = candidates.loc[picked].assign(source_split=table.column("split")[picked], split=splits)
    columns = [*RECORD_COLUMNS, "mean_max_prob", "mean_entropy", "coverage"]
    write_text_atomic(out / SELECTED_FILE, record[columns].to_csv(index=False))
    training.save(out / "manifest.csv")
    localization.save(out / LOCALIZATION_DIR / "manifest.csv")
    return training, localization
