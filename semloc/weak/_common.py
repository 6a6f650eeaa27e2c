"""Helpers shared by the weak-supervision stages: output folders, re-rooted tables, splits.

Every stage of :mod:`semloc.weak` writes a folder with a JSON *echo* of the
parameters that decide its outputs (``predict.json``, ``selection.json``, ...). The
echo makes a stage resumable (same parameters: keep what is done) and keeps a stage
from writing into a folder that belongs to something else (a dataset, another stage).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from PIL import Image

from semloc.data.images import mirrored_key
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError
from semloc.io import write_json_atomic, write_with_atomic


def prepare_output(out: Path, echo_name: str, echo: dict[str, Any]) -> bool:
    """Make ``out`` ready for a stage and write its echo; True when resuming the same run.

    A folder holding the same stage's echo with other parameters is reused from
    scratch (the caller overwrites its files); a non-empty folder without that echo
    is refused, so that no dataset or other stage output is ever overwritten.
    """
    echo_path = out / echo_name
    echo = json.loads(json.dumps(echo))
    if echo_path.is_file():
        try:
            previous = json.loads(echo_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            previous = None
        if previous == echo:
            return True
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise SemlocInputError(
            f"{out}: output folder exists and is not empty (no {echo_name} of a previous run); "
            "choose a new or empty folder"
        )
    write_json_atomic(echo_path, echo)
    return False


def save_png(path: Path, array: np.ndarray) -> None:
    """Write a uint8 (H, W) or (H, W, 3) array as a PNG, atomically."""
    write_with_atomic(path, lambda tmp: Image.fromarray(array).save(tmp))


def refuse_same_folder(out: Path, *inputs: Path) -> None:
    """Raise when the output folder is one of the input folders."""
    for folder in inputs:
        if out.resolve() == folder.resolve():
            raise SemlocInputError(f"{out}: output folder must differ from the input folder")


def table_id(table: GeoImageTable) -> str:
    """Where a table came from, as an absolute path when it is one (for the echoes)."""
    source = Path(table.source)
    return str(source.resolve()) if source.exists() else table.source


def output_keys(table: GeoImageTable) -> list[str]:
    """Each row's :func:`~semloc.data.images.mirrored_key`, to mirror under an output folder."""
    keys = []
    for path in table.paths():
        key = mirrored_key(path, table.root)
        if ".." in key.parts:
            raise SemlocInputError(f"{table.source}: image path {path!r} leaves the dataset folder")
        keys.append(key.as_posix())
    if len(set(keys)) < len(keys):
        dup = pd.Series(keys)[pd.Series(keys).duplicated()].iloc[0]
        raise SemlocInputError(f"{table.source}: two images map to the same output {dup!r}")
    return keys


def require_labels(table: GeoImageTable, purpose: str) -> None:
    """Raise naming the first rows whose ``label_path`` is empty."""
    missing = np.flatnonzero(table.column("label_path") == "")
    if len(missing):
        rows = ", ".join(str(i) for i in missing[:5]) + (" ..." if len(missing) > 5 else "")
        raise SemlocInputError(
            f"{table.source}: field 'label_path' is empty in rows {rows} ({len(missing)} rows); "
            f"{purpose} needs labelled images"
        )


def training_table(df: pd.DataFrame, root: Path, source: str) -> GeoImageTable:
    """A table of segmentation training rows (absolute paths expected).

    Localization ground truth is not needed for training and a union of datasets
    could not keep it consistent, so explicit positives are dropped; rows without
    coordinates get an empty positives mapping, which the table contract accepts.
    """
    has_positions = bool(df[["lat", "lon"]].notna().all().all())
    positives: dict[str, list[str]] | None = None if has_positions else {}
    return GeoImageTable(df, root=root, positives=positives, source=source)


def random_split(n: int, train_fraction: float, seed: int) -> np.ndarray:
    """``n`` labels ``"train"``/``"val"``: a seeded random ``train_fraction`` are ``"train"``.

    Thesis Section 3.2: both segmented sets were divided at random, 75 % training and
    25 % validation.
    """
    if not 0.0 < train_fraction < 1.0:
        raise SemlocInputError(f"train_fraction must be in (0, 1), got {train_fraction}")
    order = np.random.default_rng(seed).permutation(n)
    labels = np.full(n, "val", dtype=object)
    labels[order[: int(round(train_fraction * n))]] = "train"
    return labels


def load_predicted(predicted: GeoImageTable | str | Path) -> GeoImageTable:
    """The manifest table of :func:`~semloc.weak.predict.predict_masks` (folder, file or table)."""
    table = predicted if isinstance(predicted, GeoImageTable) else GeoImageTable.load(predicted)
    if "gt_label_path" not in table.df.columns:
        raise SemlocInputError(
            f"{table.source}: no column 'gt_label_path': not a manifest written by predict_masks"
        )
    return table


def query_rows(table: GeoImageTable, traversals: list[str] | None) -> np.ndarray:
    """Mask of the query rows of ``traversals`` (of every query traversal when None).

    Raises naming the traversals that hold no query image: pseudo labels are taken from
    query images only, never from the database that localization searches.
    """
    queries = table.query_traversals()
    if traversals is None:
        traversals = queries
    bad = sorted(set(traversals) - set(queries))
    if bad:
        raise SemlocInputError(
            f"{table.source}: not query traversal(s): {', '.join(bad)}; "
            f"query traversals: {', '.join(queries)}"
        )
    return (table.column("role") == "query") & np.isin(table.column("traversal"), traversals)


def pseudo_training_set(
    rows: GeoImageTable, label_paths: list[str], splits: np.ndarray, out: Path
) -> GeoImageTable:
    """``rows`` as pseudo-labelled training rows, saved later as ``out/manifest.csv``.

    ``label_path`` becomes ``label_paths`` (absolute), ``split`` the given train/val
    ``splits``, ``origin`` ``pseudo``; the image's split in the dataset is kept as
    ``source_split``.
    """
    df = rows.df.assign(
        label_path=label_paths,
        source_split=rows.column("split"),
        split=splits,
        origin="pseudo",
    )
    return training_table(df, out, source=str(out / "manifest.csv"))


LOCALIZATION_DIR = "localization"  # the localization table beside a training set


def localization_table(table: GeoImageTable, picked: list[int], root: Path) -> GeoImageTable:
    """Every row of a predicted table but ``picked``, with the dataset's own labels back in
    ``label_path``: the table localization is evaluated on beside a training set."""
    keep = np.ones(len(table), dtype=bool)
    keep[picked] = False
    rest = table.subset(keep)
    df = rest.df.assign(label_path=rest.column("gt_label_path")).drop(columns="gt_label_path")
    return GeoImageTable(df, root=root, positives=rest.positives, source=str(root))
