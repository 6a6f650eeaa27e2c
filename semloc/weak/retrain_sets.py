"""The *Segmented-2* training set of *Retrained-2* (thesis Section 3.2).

The thesis added the manually labelled CamVid images, with their horizon moved to
the RobotCar Seasons level (Fig. 4.4), to the pseudo-labelled *Segmented-1* set and
split the union 75 % / 25 % into training and validation images.
:func:`build_retrain2` joins the output of
:func:`~semloc.weak.select.select_pseudo_labels` (already split) with the output of
:func:`~semloc.weak.horizon.adjust_dataset` (split here with the same fraction).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from semloc.data.table import GeoImageTable
from semloc.weak._common import (
    prepare_output,
    random_split,
    refuse_same_folder,
    require_labels,
    table_id,
    training_table,
)

ECHO = "retrain2.json"


def build_retrain2(
    retrain1_dir: str | Path,
    adjusted_source_dir: str | Path,
    out: str | Path,
    train_fraction: float = 0.75,
    seed: int = 0,
) -> GeoImageTable:
    """Union of the pseudo-labelled set and the horizon-adjusted labelled source images.

    Args:
        retrain1_dir: output of ``select_pseudo_labels`` (e.g. ``runs/weak/synthtown/retrain1``).
        adjusted_source_dir: output of ``adjust_dataset`` (labelled, horizon-adjusted).
        out: folder of the union's ``manifest.csv`` (e.g. ``runs/weak/synthtown/retrain2``):
            absolute ``path`` and ``label_path``, ``split`` train | val, ``origin``
            pseudo | source. Every row has role ``query`` (a source row's own role is
            kept in ``source_role``): the union is a segmentation training set, and a
            database of the source city must not meet queries of the target city in
            the datamodule's retrieval validation.
        train_fraction: fraction of the source images in the training split.
        seed: seed of the source images' train/val split.
    """
    retrain1_dir, adjusted_source_dir, out = map(Path, (retrain1_dir, adjusted_source_dir, out))
    refuse_same_folder(out, retrain1_dir, adjusted_source_dir)
    pseudo = GeoImageTable.load(retrain1_dir)
    source = GeoImageTable.load(adjusted_source_dir)
    for table in (pseudo, source):
        require_labels(table, "the Retrained-2 training set")
    pseudo = pseudo.with_absolute_paths(out)
    source = source.rebased(
        out,
        source.absolute("path"),
        label_path=source.absolute("label_path"),
        split=random_split(len(source), train_fraction, seed),
        origin="source",
        role="query",
        source_role=source.column("role"),
    )
    echo = {
        "retrain1": table_id(pseudo),
        "adjusted_source": table_id(source),
        "train_fraction": train_fraction,
        "seed": seed,
    }
    prepare_output(out, ECHO, echo)
    df = pd.concat([pseudo.df, source.df], ignore_index=True)
    union = training_table(df, out, source=str(out / "manifest.csv"))
    union.save(out / "manifest.csv")
    return union
