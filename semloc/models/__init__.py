"""Plain ``torch.nn`` models (no Lightning): backbones, aggregators (NetVLAD, GeM, MixVPR,
BoQ), PCA projection.

The exported artefact of a trained place-recognition model is one of these
modules plus its preprocessing (``Backbone.mean`` / ``Backbone.std``).
"""

from semloc.models.aggregators import (
    AGGREGATOR_NAMES,
    AGGREGATORS,
    build_aggregator,
    build_place_recognition_net,
)
from semloc.models.backbones import BACKBONES, Backbone, build_backbone
from semloc.models.boq import BoQ
from semloc.models.gem import GeM
from semloc.models.mixvpr import MixVPR
from semloc.models.netvlad import (
    NetVLAD,
    PlaceRecognitionNet,
    kmeans_centroids,
    sample_local_features,
    soft_assignment_alpha,
)
from semloc.models.pca import PCAProjection, fit_pca

__all__ = [
    "AGGREGATORS",
    "AGGREGATOR_NAMES",
    "BACKBONES",
    "Backbone",
    "BoQ",
    "GeM",
    "MixVPR",
    "NetVLAD",
    "PCAProjection",
    "PlaceRecognitionNet",
    "build_aggregator",
    "build_backbone",
    "build_place_recognition_net",
    "fit_pca",
    "kmeans_centroids",
    "sample_local_features",
    "soft_assignment_alpha",
]
