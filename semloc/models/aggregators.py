"""The one registry of aggregators (the pooling layer of a place-recognition network),
and the constructor of the network built on it.

=============  ===========================================  ==============================
name           what it pools                                descriptor size
=============  ===========================================  ==============================
``netvlad``    residuals to K soft-assigned centroids       ``K x C`` (thesis; the default)
               (:mod:`semloc.models.netvlad`)
``gem``        generalised mean per channel                 ``C``, or ``output_dim``
               (:mod:`semloc.models.gem`)
``mixvpr``     feature mixers, channel and row projections  ``out_channels x out_rows``
               (:mod:`semloc.models.mixvpr`)
``boq``        learnt queries cross-attending the map       ``proj_channels x row_dim``
               (:mod:`semloc.models.boq`)
=============  ===========================================  ==============================

Every aggregator takes the backbone's ``(B, C, h, w)`` map, so it sits on any backbone
of :mod:`semloc.models.backbones`, and returns L2-normalised ``(B, D)`` descriptors, on
RGB (LD) and on colour-coded masks (SD) alike. A config selects one by name
(``model.init_args.aggregator``) and sets its arguments (``aggregator_args``), checked
here against :data:`AGGREGATORS` so a bad one is a one-line error naming the field.
NetVLAD's ``K`` and input normalisation are the network's own ``num_clusters`` and
``normalize_input`` (as every checkpoint and bundle made before the registry names them).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from torch import nn

from semloc.errors import (
    BOOLEAN,
    Check,
    SemlocInputError,
    check_fields,
    integer,
    list_of,
    number,
    optional,
)
from semloc.models.backbones import build_backbone
from semloc.models.boq import BoQ
from semloc.models.gem import GeM
from semloc.models.mixvpr import MixVPR
from semloc.models.netvlad import MAX_CLUSTERS, NetVLAD, PlaceRecognitionNet, aggregator_size
from semloc.models.pca import PCAProjection

MAX_WIDTH = 4096
"""Most channels (or rows, queries, outputs) an aggregator argument may ask for: a bound
that keeps a garbled value from becoming a huge allocation."""


@dataclass(frozen=True)
class AggregatorSpec:
    """One registered aggregator: its class (built as ``type(dim, **arguments)``) and the
    checks of the arguments it takes."""

    type: type[nn.Module]
    checks: Mapping[str, Check]


AGGREGATORS: dict[str, AggregatorSpec] = {
    "netvlad": AggregatorSpec(
        NetVLAD, {"num_clusters": integer(1, MAX_CLUSTERS), "normalize_input": BOOLEAN}
    ),
    "gem": AggregatorSpec(
        GeM, {"p": number(1, 100), "output_dim": optional(integer(1, MAX_WIDTH))}
    ),
    "mixvpr": AggregatorSpec(
        MixVPR,
        {
            "grid": list_of(integer(1, 256), 2),
            "out_channels": integer(1, MAX_WIDTH),
            "out_rows": integer(1, MAX_WIDTH),
            "mix_depth": integer(0, 64),
            "mlp_ratio": number(0.01, 16),
        },
    ),
    "boq": AggregatorSpec(
        BoQ,
        {
            "proj_channels": integer(1, MAX_WIDTH),
            "num_queries": integer(1, MAX_WIDTH),
            "num_layers": integer(1, 16),
            "row_dim": integer(1, MAX_WIDTH),
            "heads": optional(integer(1, 256)),
        },
    ),
}
AGGREGATOR_NAMES: tuple[str, ...] = tuple(AGGREGATORS)


def check_aggregator_arguments(
    name: str, arguments: Mapping[str, Any] | None, prefix: str = "aggregator_args."
) -> dict[str, Any]:
    """``arguments`` of aggregator ``name`` as a dict, or a one-line error naming the
    unknown aggregator, the unknown argument or the bad value (after ``prefix``)."""
    if name not in AGGREGATORS:
        raise SemlocInputError(f"unknown aggregator {name!r}; valid: {', '.join(AGGREGATOR_NAMES)}")
    if arguments is not None and not isinstance(arguments, Mapping):
        raise SemlocInputError(f"{prefix.rstrip('.')}: expected a mapping, got {arguments!r}")
    given = dict(arguments or {})
    checks = AGGREGATORS[name].checks
    unknown = sorted(set(given) - set(checks))
    if unknown:
        raise SemlocInputError(
            f"{prefix}{unknown[0]}: not an argument of {name} (valid: {', '.join(checks)})"
        )
    check_fields(given, {k: c for k, c in checks.items() if k in given}, prefix=prefix)
    if name == "boq":
        _check_heads(given, prefix)
    return given


def _check_heads(arguments: Mapping[str, Any], prefix: str) -> None:
    """BoQ's token width must split evenly over its attention heads."""
    width = arguments.get("proj_channels", 512)
    heads = arguments.get("heads") or max(1, width // 64)
    if width % heads:
        raise SemlocInputError(f"{prefix}heads: {heads} heads do not divide proj_channels {width}")


def build_aggregator(name: str, dim: int, arguments: Mapping[str, Any] | None = None) -> nn.Module:
    """Aggregator ``name`` on ``dim``-channel maps, with its checked ``arguments``."""
    checked = check_aggregator_arguments(name, arguments)
    if "grid" in checked:
        checked["grid"] = tuple(checked["grid"])
    return AGGREGATORS[name].type(dim=dim, **checked)


def build_place_recognition_net(
    backbone: str,
    pretrained: str | None = None,
    trainable_from: str | None = None,
    num_clusters: int = 64,
    pca_dim: int | None = None,
    pca_whiten: bool = True,
    normalize_input: bool = True,
    aggregator: str = "netvlad",
    aggregator_args: Mapping[str, Any] | None = None,
) -> PlaceRecognitionNet:
    """Backbone ``backbone`` (:func:`~semloc.models.backbones.build_backbone`) + the
    ``aggregator`` (NetVLAD with ``num_clusters`` clusters by default) + an (unfitted)
    ``pca_dim`` projection when given.

    The one constructor of the network, shared by training
    (:class:`~semloc.tasks.place_recognition.PlaceRecognitionModule`) and by zoo bundles,
    which rebuild it from these arguments and then load its weights.
    """
    arguments = dict(aggregator_args or {})
    if aggregator == "netvlad":
        arguments = {"num_clusters": num_clusters, "normalize_input": normalize_input, **arguments}
    features = build_backbone(backbone, pretrained, trainable_from)
    pooling = build_aggregator(aggregator, features.out_channels, arguments)
    output_dim = aggregator_size(pooling, "output_dim")
    projection = PCAProjection(output_dim, pca_dim, pca_whiten) if pca_dim else None
    return PlaceRecognitionNet(features, pooling, projection)
