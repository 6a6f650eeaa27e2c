"""CamVid 11-class label convention shared by every stage (SegNet ordering and colours).

Class ids 0..10 follow the SegNet CamVid reduction used in the thesis; id 11 is void
(unlabelled). ``CAMVID_PALETTE`` holds the standard SegNet colour of each class, so
colour-coded label images look the same in SynthTown contact sheets, segmentation
logs and reports.
"""

from __future__ import annotations

import numpy as np

CAMVID_CLASSES: tuple[str, ...] = (
    "Sky",
    "Building",
    "Pole",
    "Road",
    "Pavement",
    "Tree",
    "SignSymbol",
    "Fence",
    "Car",
    "Pedestrian",
    "Bicyclist",
)
N_CLASSES = len(CAMVID_CLASSES)
VOID = 11

SKY, BUILDING, POLE, ROAD, PAVEMENT, TREE, SIGN_SYMBOL, FENCE, CAR, PEDESTRIAN, BICYCLIST = range(
    N_CLASSES
)

CAMVID_PALETTE: np.ndarray = np.array(
    [
        (128, 128, 128),  # Sky
        (128, 0, 0),  # Building
        (192, 192, 128),  # Pole
        (128, 64, 128),  # Road
        (60, 40, 222),  # Pavement
        (128, 128, 0),  # Tree
        (192, 128, 128),  # SignSymbol
        (64, 64, 128),  # Fence
        (64, 0, 128),  # Car
        (64, 64, 0),  # Pedestrian
        (0, 128, 192),  # Bicyclist
    ],
    dtype=np.uint8,
)
CAMVID_PALETTE.setflags(write=False)
VOID_COLOUR = np.array((0, 0, 0), dtype=np.uint8)


def colorize(labels: np.ndarray) -> np.ndarray:
    """(H, W) class ids → (H, W, 3) uint8 CamVid colours; void and unknown ids are black."""
    lut = np.zeros((256, 3), dtype=np.uint8)
    lut[:N_CLASSES] = CAMVID_PALETTE
    return lut[np.asarray(labels, dtype=np.uint8)]
