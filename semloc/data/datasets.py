"""Torch datasets over a GeoImageTable: one image (RGB or colour-coded mask) per row.

``modality="rgb"`` reads the photograph; ``modality="segmentation"`` reads a label
map and colour-codes it with the CamVid palette, which is the input of the SD-VL
network (thesis Section 3.4.2). Label maps come from the table's ``label_path``
(ground truth) or, with ``mask_dir``, from a segmentation model's predictions
written as ``<mask_dir>/<path with .png suffix>``.

:class:`LabelledImageDataset` serves (photograph, label map) pairs for training and
scoring the segmentation network itself (thesis Section 3.2).
"""

from __future__ import annotations

from pathlib import Path

import albumentations as A
import numpy as np
import torch
from albumentations.pytorch import ToTensorV2
from torch.utils.data import Dataset

from semloc.data.augment import photometric_steps
from semloc.data.images import load_label, load_rgb, mirrored_key
from semloc.data.palette import VOID, colorize
from semloc.data.resize import INTERPOLATION, Modality
from semloc.data.table import GeoImageTable
from semloc.errors import SemlocInputError


def build_transform(
    image_size: tuple[int, int],
    augment: bool | str = False,
    modality: Modality = "rgb",
    seed: int | None = None,
) -> A.Compose:
    """Resize to (H, W), optional photometric augmentation (RGB only; ``augment`` names a
    preset of :mod:`semloc.data.augment`, ``True`` = ``colour``), scale to [0, 1].

    Colour-coded masks are resized with nearest neighbour so no new colours appear.
    Per-network normalisation happens inside the model (``Backbone.forward``).
    ``seed`` seeds the augmentation: albumentations 2.x draws from its own generator,
    which no global seed reaches (None = a fresh random state).
    """
    h, w = image_size
    steps: list = [A.Resize(h, w, interpolation=INTERPOLATION[modality])]
    if modality == "rgb":
        steps += photometric_steps(augment)
    steps += [A.ToFloat(max_value=255.0), ToTensorV2()]
    return A.Compose(steps, seed=seed)


def mask_path(mask_dir: Path, image_path: str, root: Path | None = None) -> Path:
    """Where a predicted label map of ``image_path`` (a path of a table with folder
    ``root``) lives under ``mask_dir``: the layout ``semloc segment predict`` writes."""
    return mask_dir / mirrored_key(image_path, root)


class GeoImageDataset(Dataset):
    """Rows of a table as ``{"image": (3, H, W) float tensor, "index": row}`` samples."""

    def __init__(
        self,
        table: GeoImageTable,
        transform: A.Compose,
        modality: Modality = "rgb",
        mask_dir: str | Path | None = None,
    ) -> None:
        if modality not in ("rgb", "segmentation"):
            raise SemlocInputError(f"modality must be rgb or segmentation, got {modality!r}")
        if modality == "segmentation" and mask_dir is None and (table.df["label_path"] == "").any():
            raise SemlocInputError(
                f"{table.source}: modality 'segmentation' needs label_path for every row "
                "or a mask_dir of predicted masks"
            )
        self.table = table
        self.transform = transform
        self.modality = modality
        self.mask_dir = Path(mask_dir) if mask_dir is not None else None
        # plain lists: a pandas row look-up per image cost 0.3 ms (a quarter of its decoding)
        self._paths: list[str] = table.df["path"].tolist()
        self._label_paths: list[str] = table.df["label_path"].tolist()

    def __len__(self) -> int:
        return len(self.table)

    def read(self, index: int) -> np.ndarray:
        """The (H, W, 3) uint8 network input of row ``index`` before the transform."""
        path = self._paths[index]
        if self.modality == "rgb":
            return load_rgb(self.table.resolve(path))
        if self.mask_dir is not None:
            return colorize(load_label(mask_path(self.mask_dir, path, self.table.root)))
        return colorize(load_label(self.table.resolve(self._label_paths[index])))

    def __getitem__(self, index: int) -> dict[str, torch.Tensor | int]:
        return {"image": self.transform(image=self.read(index))["image"], "index": index}


# Random rescaling of training images around the network size (DeepLab's usual
# 0.5-2.0 is too much for 11 classes on small CPU-sized inputs).
TRAIN_SCALE_LIMIT = (-0.25, 0.5)


def build_joint_transform(
    image_size: tuple[int, int],
    train: bool = False,
    augment: bool | str = False,
    seed: int | None = None,
) -> A.Compose:
    """Image and label map to (H, W) together (albumentations' ``mask`` target).

    Evaluation: resize (label by nearest neighbour). Training adds the same random
    rescale (x0.75-1.5), crop back to (H, W) (padding labelled void) and horizontal
    flip to both, plus the photometric preset ``augment`` (:mod:`semloc.data.augment`) on
    the image alone. ``seed`` seeds the
    random steps (see :func:`build_transform`).
    """
    h, w = image_size
    steps: list = [A.Resize(h, w)]
    if train:
        steps += [
            A.RandomScale(scale_limit=TRAIN_SCALE_LIMIT, p=1.0),
            A.RandomCrop(h, w, pad_if_needed=True, fill=0, fill_mask=VOID),
            A.HorizontalFlip(p=0.5),
        ]
        steps += photometric_steps(augment)
    steps += [A.ToFloat(max_value=255.0), ToTensorV2()]
    return A.Compose(steps, seed=seed)


class LabelledImageDataset(Dataset):
    """Rows with a ``label_path`` as ``{"image", "label", "index"}`` samples.

    ``image`` is (3, H, W) float RGB in [0, 1], ``label`` (H, W) long class ids with
    every id above :data:`~semloc.data.palette.VOID` (e.g. 255) mapped to void, so
    that the loss and metrics ignore one id only.
    """

    def __init__(self, table: GeoImageTable, transform: A.Compose) -> None:
        unlabelled = (table.df["label_path"] == "").to_numpy()
        if unlabelled.any():
            first = table.df.loc[unlabelled, "path"].iloc[0]
            raise SemlocInputError(
                f"{table.source}: {int(unlabelled.sum())} images have no label_path, e.g. {first}"
            )
        self.table = table
        self.transform = transform

    def __len__(self) -> int:
        return len(self.table)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor | int]:
        row = self.table.df.iloc[index]
        image = load_rgb(self.table.resolve(row["path"]))
        label = np.minimum(load_label(self.table.resolve(row["label_path"])), VOID)
        if label.shape != image.shape[:2]:
            raise SemlocInputError(
                f"{row['label_path']}: label map is {label.shape[1]}x{label.shape[0]}, "
                f"its image {row['path']} {image.shape[1]}x{image.shape[0]}"
            )
        out = self.transform(image=image, mask=label)
        return {"image": out["image"], "label": out["mask"].long(), "index": index}
