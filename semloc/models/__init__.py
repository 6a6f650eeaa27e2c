"""Plain ``torch.nn`` models (no Lightning): backbones, NetVLAD, PCA projection.

The exported artefact of a trained place-recognition model is one of these
modules plus its preprocessing (``Backbone.mean`` / ``Backbone.std``).
"""

from semloc.models.backbones import BACKBONES, Backbone, build_backbone
from semloc.models.netvlad import (
    NetVLAD,
    PlaceRecognitionNet,
    build_place_recognition_net,
    kmeans_centroids,
    sample_local_features,
    soft_assignment_alpha,
)
from semloc.models.pca import PCAProjection, fit_pca

__all__ = [
    "BACKBONES",
    "Backbone",
    "NetVLAD",
    "PCAProjection",
    "PlaceRecognitionNet",
    "build_backbone",
    "build_place_recognition_net",
    "fit_pca",
    "kmeans_centroids",
    "sample_local_features",
    "soft_assignment_alpha",
]
