"""The authors' released MixVPR and BoQ ResNet-50 checkpoints, loaded by path.

A user who has the files (nothing is downloaded) loads them onto semloc's own modules:
``resnet50`` (torchvision's network cut after layer3, :mod:`semloc.models.backbones`)
and :class:`~semloc.models.mixvpr.MixVPR` / :class:`~semloc.models.boq.BoQ`. The files'
key names are mapped onto semloc's, the aggregator's arguments are read from the
tensors' shapes, and every shape is compared with the network semloc would build
*before* it is built (on the ``meta`` device, which allocates nothing): a file of another
layout is refused in one line naming the file and the first key that does not fit.

=========  ====================================  ==================================
file       backbone keys                          aggregator keys
=========  ====================================  ==================================
MixVPR     ``backbone.model.{conv1,bn1,layer1..3}``  ``aggregator.mix.<i>.mix.{0,1,3}``
                                                   (norm, expand, shrink),
                                                   ``aggregator.channel_proj``,
                                                   ``aggregator.row_proj``
BoQ        ``backbone.net.{0,1,4,5,6}``             ``aggregator.proj_c``,
           (conv1, bn1, layer1..3)                  ``aggregator.norm_input``,
                                                   ``aggregator.boqs.<i>.{encoder,queries,
                                                   self_attn,norm_q,cross_attn,norm_out}``,
                                                   ``aggregator.fc``
=========  ====================================  ==================================

A Lightning checkpoint (``{"state_dict": ...}``) is unwrapped first. Both models take
ImageNet-normalised RGB, which semloc's backbone does itself; MixVPR's mixers are sized
for the 20 x 20 map of a 320 x 320 image (other sizes are pooled to it), BoQ runs at any
size.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Literal

import torch
from torch import Tensor

from semloc.errors import SemlocInputError
from semloc.models.aggregators import build_place_recognition_net
from semloc.models.netvlad import PlaceRecognitionNet

Published = Literal["mixvpr", "boq"]
PUBLISHED: tuple[Published, ...] = ("mixvpr", "boq")
BACKBONE = "resnet50"

_BOQ_BACKBONE = {"0": "conv1", "1": "bn1", "4": "layer1", "5": "layer2", "6": "layer3"}
_MIXVPR_MIXER = {"0": "norm", "1": "expand", "3": "shrink"}
_BOQ_BLOCK = {
    "encoder": "encoder",
    "queries": "queries",
    "self_attn": "query_attention",
    "norm_q": "query_norm",
    "cross_attn": "cross_attention",
    "norm_out": "output_norm",
}
_BOQ_TOP = {"proj_c": "input_projection", "norm_input": "input_norm", "fc": "row_projection"}


def _mixvpr_key(key: str) -> str | None:
    """semloc's name of a MixVPR file key (None: not a key of the published layout)."""
    if key.startswith("backbone.model."):
        return "backbone." + key.removeprefix("backbone.model.")
    mixer = re.fullmatch(r"aggregator\.mix\.(\d+)\.mix\.(\d+)\.(.+)", key)
    if mixer and mixer[2] in _MIXVPR_MIXER:
        return f"mixvpr.mixer.{mixer[1]}.{_MIXVPR_MIXER[mixer[2]]}.{mixer[3]}"
    for theirs, ours in (("channel_proj", "channel_projection"), ("row_proj", "row_projection")):
        if key.startswith(f"aggregator.{theirs}."):
            return f"mixvpr.{ours}." + key.removeprefix(f"aggregator.{theirs}.")
    return None


def _boq_key(key: str) -> str | None:
    """semloc's name of a BoQ file key (None: not a key of the published layout)."""
    layer = re.fullmatch(r"backbone\.net\.(\d+)\.(.+)", key)
    if layer:
        return (
            f"backbone.{_BOQ_BACKBONE[layer[1]]}.{layer[2]}" if layer[1] in _BOQ_BACKBONE else None
        )
    block = re.fullmatch(r"aggregator\.boqs\.(\d+)\.([a-z_]+)(\..+)?", key)
    if block and block[2] in _BOQ_BLOCK:
        return f"boq.blocks.{block[1]}.{_BOQ_BLOCK[block[2]]}{block[3] or ''}"
    top = re.fullmatch(r"aggregator\.([a-z_]+)\.(.+)", key)
    if top and top[1] in _BOQ_TOP:
        return f"boq.{_BOQ_TOP[top[1]]}.{top[2]}"
    return None


def _mixvpr_arguments(state: PublishedState, where: str) -> dict[str, Any]:
    """MixVPR's arguments, from the shapes of the mapped tensors."""
    hidden, positions = _shape(state, "mixvpr.mixer.0.expand.weight", where)
    side = math.isqrt(positions)
    if side * side != positions:
        raise SemlocInputError(
            f"{where}: aggregator.mix.0.mix.1.weight mixes {positions} positions, not a "
            "square map (the published models are 20 x 20)"
        )
    out_channels, _ = _shape(state, "mixvpr.channel_projection.weight", where)
    out_rows, _ = _shape(state, "mixvpr.row_projection.weight", where)
    return {
        "grid": [side, side],
        "out_channels": out_channels,
        "out_rows": out_rows,
        "mix_depth": _count(state, r"mixvpr\.mixer\.(\d+)\."),
        "mlp_ratio": hidden / positions,
    }


def _boq_arguments(state: PublishedState, where: str) -> dict[str, Any]:
    """BoQ's arguments, from the shapes of the mapped tensors (heads: the authors' d // 64)."""
    proj_channels = _shape(state, "boq.input_projection.weight", where)[0]
    num_queries = _shape(state, "boq.blocks.0.queries", where)[1]
    row_dim = _shape(state, "boq.row_projection.weight", where)[0]
    return {
        "proj_channels": proj_channels,
        "num_queries": num_queries,
        "num_layers": _count(state, r"boq\.blocks\.(\d+)\."),
        "row_dim": row_dim,
    }


_LAYOUTS: dict[str, tuple[Callable[[str], str | None], Callable[..., dict[str, Any]]]] = {
    "mixvpr": (_mixvpr_key, _mixvpr_arguments),
    "boq": (_boq_key, _boq_arguments),
}


def _shape(state: PublishedState, key: str, where: str) -> tuple[int, ...]:
    if key not in state:
        raise SemlocInputError(f"{where}: no tensor for {key} (not a published layout)")
    return tuple(state[key].shape)


def _count(state: Mapping[str, Tensor], pattern: str) -> int:
    """How many numbered blocks the keys matching ``pattern`` (one group) name."""
    return len({m[1] for k in state if (m := re.match(pattern, k))})


class PublishedState(dict[str, Tensor]):
    """A published file's tensors under semloc's key names; ``file_keys`` gives each one's
    name in the file (for the error messages)."""

    def __init__(self, tensors: Mapping[str, Tensor], file_keys: Mapping[str, str]) -> None:
        super().__init__(tensors)
        self.file_keys = dict(file_keys)

    def named(self, key: str) -> str:
        """``key`` as the file names it, and as semloc does."""
        theirs = self.file_keys.get(key)
        return f"{theirs} (semloc {key})" if theirs and theirs != key else key


def read_published(path: str | Path, kind: str) -> PublishedState:
    """The tensors of a published ``kind`` file under semloc's key names.

    Read with ``torch.load(weights_only=True)`` (never runs pickled code), memory-mapped
    where the file format allows it; a file key outside the published layout is refused
    in one line naming the file and the key.
    """
    if kind not in _LAYOUTS:
        raise SemlocInputError(f"published {kind!r}: expected one of {', '.join(PUBLISHED)}")
    path = Path(path)
    if not path.is_file():
        raise SemlocInputError(f"{path}: published {kind} weights file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except Exception as exc:  # corrupt, not a zip file, or holding pickled code
        raise SemlocInputError(
            f"{path}: cannot read a state dict ({type(exc).__name__}: {exc})"
        ) from exc
    if isinstance(state, Mapping) and isinstance(state.get("state_dict"), Mapping):
        state = state["state_dict"]  # a Lightning checkpoint
    if not isinstance(state, Mapping) or not all(isinstance(v, Tensor) for v in state.values()):
        raise SemlocInputError(f"{path}: expected a state dict (name -> tensor)")
    rename, _ = _LAYOUTS[kind]
    mapped: dict[str, Tensor] = {}
    file_keys: dict[str, str] = {}
    for key, tensor in state.items():
        ours = rename(str(key))
        if ours is None:
            raise SemlocInputError(f"{path}: {key} is not a key of the published {kind} layout")
        mapped[ours], file_keys[ours] = tensor, str(key)
    return PublishedState(mapped, file_keys)


def check_published(
    net: PlaceRecognitionNet, state: PublishedState, where: str
) -> dict[str, Tensor]:
    """``state`` (semloc names) restricted to ``net``'s tensors, once every one of them is
    there with ``net``'s shape; otherwise one line naming ``where`` and the key. ``net``
    may live on the ``meta`` device (shapes only)."""
    expected = net.state_dict()
    for key, tensor in expected.items():
        if key.endswith("num_batches_tracked") and key not in state:
            continue  # a counter that older files leave out
        if key not in state:
            raise SemlocInputError(f"{where}: no tensor for {key} in the file")
        if tuple(state[key].shape) != tuple(tensor.shape):
            raise SemlocInputError(
                f"{where}: {state.named(key)} is {tuple(state[key].shape)} in the file, "
                f"{tuple(tensor.shape)} in the model"
            )
    return {k: state[k] for k in expected if k in state}


def load_published(path: str | Path, kind: str) -> PlaceRecognitionNet:
    """ResNet-50 + MixVPR or BoQ (``kind``) with the weights of the authors' file ``path``,
    in eval mode: its arguments read from the file, its shapes checked on the ``meta``
    device before the network is built."""
    state = read_published(path, kind)
    _, arguments_of = _LAYOUTS[kind]
    arguments = arguments_of(state, str(path))
    with torch.device("meta"):
        shapes = build_place_recognition_net(BACKBONE, aggregator=kind, aggregator_args=arguments)
    weights = check_published(shapes, state, str(path))
    net = build_place_recognition_net(BACKBONE, aggregator=kind, aggregator_args=arguments)
    net.load_state_dict(weights, strict=False)  # every tensor checked above
    return net.eval()
