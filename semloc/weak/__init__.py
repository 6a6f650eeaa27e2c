"""Weakly supervised retraining of the segmentation model (thesis Section 3.2, Fig. 4.4).

The stages, each a folder on disk:

1. :func:`predict_masks`: the pretrained model pseudo-labels every image.
2. :func:`select_pseudo_labels`: about 150 best-labelled query images per traversal,
   spread along the route, become the *Retrained-1* training set and leave the
   localization table.
3. :func:`adjust_dataset`: the labelled source-domain images (CamVid's role) get the
   horizon level of the localization images.
4. :func:`build_retrain2`: pseudo-labelled + horizon-adjusted source images, the
   *Retrained-2* training set.

Beside step 2, :func:`select_class_balanced` (class-balanced self-training, CBST) keeps,
in every train/val query image, the most confident pixels of each class as labels
(the rest void) instead of trusting every pixel of a few confident images.
"""

from semloc.weak.horizon import (
    adjust_dataset,
    adjust_horizon,
    estimate_horizon,
    horizon_from_pitch,
    table_horizon,
)
from semloc.weak.predict import predict_masks, read_confidence
from semloc.weak.retrain_sets import build_retrain2
from semloc.weak.select import select_pseudo_labels
from semloc.weak.self_training import class_thresholds, select_class_balanced

__all__ = [
    "adjust_dataset",
    "adjust_horizon",
    "build_retrain2",
    "class_thresholds",
    "estimate_horizon",
    "horizon_from_pitch",
    "predict_masks",
    "read_confidence",
    "select_class_balanced",
    "select_pseudo_labels",
    "table_horizon",
]
