"""The descriptors of a training step's tuples, each distinct image computed once, and the
frozen part of the backbone computed once per image for the whole fit.

A step of ``B`` tuples holds ``B`` queries, ``B`` positives and ``B x N`` negatives
(padded by repeating the first), and the same database image is often the positive or a
negative of several tuples: a profile of ``configs/netvlad/synthtown_rgb.yaml`` training,
made before this module existed, counted a median of 35 distinct images of 44 a step.
:meth:`TupleInputs.descriptors` runs the network on the distinct images only and gathers
the rows back, so the loss is unchanged. The trainable batch-norm layers then take
their batch statistics over distinct images, each counted once, rather than weighting
an image by how many tuples it serves in the step.

The layers before ``trainable_from`` are frozen and in eval mode
(:meth:`~semloc.models.backbones.Backbone.freeze_before`), so their output is a fixed
function of the image as long as the image is: without augmentation. The frozen-prefix
cache keeps that output per image (float32, on the CPU, up to ``cache_mb``; images past
the cap are computed each time) and the step runs only the trainable rest. It is built
for one fit, one frozen set and one image pipeline; the task turns it off when the
training images are augmented (``PlaceRecognitionModule``, ``frozen_cache_mb``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import cast

import torch
from torch import Tensor
from torch.utils.data import Dataset

from semloc.models.backbones import Backbone
from semloc.models.netvlad import PlaceRecognitionNet

Row = tuple[str, int]
"""(``"query"`` or ``"database"``, row index in that training table)."""


class TupleInputs:
    """Descriptors of rows of the training query and database tables (see the module
    docstring): ``distinct`` runs each distinct row once, ``cache_mb`` > 0 caches the
    frozen prefix. With neither, every row of every tuple is decoded and run, as the
    thesis's training loop does. Batches go to the network in ``memory_format``."""

    def __init__(
        self,
        datasets: Mapping[str, Dataset],
        cache_mb: int,
        distinct: bool,
        memory_format: torch.memory_format = torch.contiguous_format,
    ) -> None:
        self.datasets = datasets
        self.memory_format = memory_format
        self.cache_bytes = int(cache_mb) << 20
        self.distinct = distinct
        self._prefixes: dict[Row, Tensor] = {}
        self._held = 0
        self.hits = self.misses = 0

    def _image(self, row: Row) -> Tensor:
        sample = self.datasets[row[0]][row[1]]  # {"image", "index"}
        return sample["image"]

    def _prefix_batch(self, net: PlaceRecognitionNet, rows: Sequence[Row]) -> Tensor:
        """Frozen-prefix outputs of ``rows``: cached ones read, the others computed together
        (no gradient: frozen) and kept while the cache has room."""
        backbone = cast(Backbone, net.backbone)
        device = backbone.input_mean.device
        missing = list(dict.fromkeys(r for r in rows if r not in self._prefixes))
        computed: dict[Row, Tensor] = {}
        if missing:
            with torch.no_grad():
                images = torch.stack([self._image(r) for r in missing]).to(device)
                images = images.contiguous(memory_format=self.memory_format)
                outputs = backbone.frozen_prefix(images).cpu()
            for row, output in zip(missing, outputs, strict=True):
                computed[row] = output
                size = output.numel() * output.element_size()
                if self._held + size <= self.cache_bytes:
                    self._prefixes[row] = output
                    self._held += size
        self.hits += len(rows) - len(missing)
        self.misses += len(missing)
        stacked = [self._prefixes[r] if r in self._prefixes else computed[r] for r in rows]
        return torch.stack(stacked).to(device).contiguous(memory_format=self.memory_format)

    def descriptors(self, net: PlaceRecognitionNet, rows: Sequence[Row]) -> Tensor:
        """``(len(rows), D)`` descriptors of ``rows``, with gradients for the trainable
        layers."""
        backbone = cast(Backbone, net.backbone)
        run = list(dict.fromkeys(rows)) if self.distinct else list(rows)
        if self.cache_bytes > 0 and backbone.frozen_prefix_length > 0:
            out = net.head(backbone.trainable_suffix(self._prefix_batch(net, run)))
        else:
            images = torch.stack([self._image(r) for r in run]).to(backbone.input_mean.device)
            out = net(images.contiguous(memory_format=self.memory_format))
        if not self.distinct:
            return out
        # rows gathered back by a 0/1 matrix product, not by indexing: the gradient of an
        # index with repeats is accumulated in a thread-dependent order on the CPU (two
        # identical fits differed); the product's is fixed and its values are exact
        position = {row: i for i, row in enumerate(run)}
        gather = torch.zeros(len(rows), len(run), dtype=out.dtype, device=out.device)
        gather[torch.arange(len(rows)), [position[r] for r in rows]] = 1.0
        return gather @ out
