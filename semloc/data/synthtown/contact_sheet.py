"""Contact sheets: one overview PNG per traversal, frames above their colour-coded labels.

For the report and for eyeballing a dataset: a grid of frames spread evenly along
each traversal, every RGB image directly above its CamVid-coloured label map.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from semloc.data.images import load_label, load_rgb
from semloc.data.palette import colorize
from semloc.data.table import GeoImageTable
from semloc.io import write_with_atomic

TITLE_H = 14
GAP = 2


def _tile(table: GeoImageTable, row) -> np.ndarray:
    rgb = load_rgb(table.resolve(row.path))
    if not row.label_path:
        return rgb
    labels = colorize(load_label(table.resolve(row.label_path)))
    return np.concatenate([rgb, labels], axis=0)


def _sheet(tiles: list[np.ndarray], columns: int, title: str) -> Image.Image:
    h, w = tiles[0].shape[:2]
    rows = -(-len(tiles) // columns)
    sheet = Image.new("RGB", (columns * (w + GAP) + GAP, TITLE_H + rows * (h + GAP) + GAP), "white")
    for i, tile in enumerate(tiles):
        img = Image.fromarray(tile).resize((w, h))
        sheet.paste(img, (GAP + (i % columns) * (w + GAP), TITLE_H + (i // columns) * (h + GAP)))
    ImageDraw.Draw(sheet).text((GAP + 2, 1), title, fill="black")
    return sheet


def save_contact_sheets(
    table: GeoImageTable, out_dir: str | Path, frames: int = 8, columns: int = 4
) -> list[Path]:
    """Write ``contact_<traversal>.png`` for every traversal of ``table``; returns the paths.

    Each sheet shows ``frames`` images spread evenly along the traversal (by frame
    index), labels below each image when the table has label paths.
    """
    out_dir = Path(out_dir)
    written = []
    for trav in table.traversals:
        rows = table.df[table.df["traversal"] == trav].sort_values("frame")
        pick = rows.iloc[
            np.unique(np.linspace(0, len(rows) - 1, min(frames, len(rows))).round().astype(int))
        ]
        tiles = [_tile(table, r) for r in pick.itertuples()]
        conditions = ", ".join(dict.fromkeys(pick["condition"]))
        sheet = _sheet(
            tiles, min(columns, len(tiles)), f"{trav} ({conditions}), {len(rows)} images"
        )
        target = out_dir / f"contact_{trav}.png"
        write_with_atomic(target, partial(sheet.save, format="PNG"))
        written.append(target)
    return written
