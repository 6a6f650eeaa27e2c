"""The NetVLAD pooling layer and the place-recognition network built on it (thesis 3.4.1).

NetVLAD (Arandjelović et al., 2016) turns a local-feature map ``x_i`` (i over the
``h x w`` positions) into a fixed-length vector with ``K`` clusters::

    a_k(x_i) = exp(w_k . x_i + b_k) / sum_k' exp(w_k' . x_i + b_k')     (soft assignment)
    V_k      = sum_i a_k(x_i) (x_i - c_k)                             (residual aggregation)
    V        = L2(concat_k L2(V_k))                                   (intra + global norm)

initialised as in the paper, ``w_k = 2 alpha c_k`` and ``b_k = -alpha ||c_k||^2`` (so
that ``a_k`` is a softmax of ``-alpha ||x_i - c_k||^2``), but with the centroid
direction ``c_k / ||c_k||`` in the assignment as the reference vladv1 code does
(k-means centroids of unit features are shorter than 1; the residuals use the raw
``c_k``). ``w, b, c`` are then trained independently. The centroids come from
k-means on local features of the training images (:func:`sample_local_features`,
:func:`kmeans_centroids`, :meth:`NetVLAD.initialise`). With K = 64 the descriptor is
16,384-d for AlexNet and 32,768-d for VGG16.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from semloc.errors import SemlocInputError
from semloc.models.inference import batch_images, evaluation_mode
from semloc.models.pca import PCAProjection

SECOND_NEAREST_WEIGHT = 0.01  # at init, the 2nd-nearest centroid gets 1/100 of the nearest's weight


def soft_assignment_alpha(centroids: Tensor, local_features: Tensor) -> float:
    """The ``alpha`` that makes the soft assignment of the sampled features as sharp as in
    the reference PyTorch NetVLAD (pytorch-NetVLAD ``init_params``, vladv1).

    There, on L2-normalised features and centroids, ``alpha_ref = -log(0.01) /
    mean(dots[:, 0] - dots[:, 1])`` (the gap between the nearest and second-nearest
    centroid similarities) multiplies ``dots``: on average the nearest centroid gets
    100 times the weight of the second. Our logits are ``2 alpha c.x - alpha``
    (paper form, unit-norm ``c``), so the same assignment needs ``alpha_ref / 2``.
    """
    if centroids.shape[0] < 2:
        raise SemlocInputError("NetVLAD needs at least 2 clusters to derive alpha")
    centroids = F.normalize(centroids.float(), dim=1)
    dots = F.normalize(local_features.to(centroids), dim=1) @ centroids.T
    top2 = dots.topk(2, dim=1).values
    gap = float((top2[:, 0] - top2[:, 1]).mean())
    if not gap > 0:
        raise SemlocInputError("cannot derive NetVLAD alpha: features are equidistant to centroids")
    return -math.log(SECOND_NEAREST_WEIGHT) / gap / 2


MAX_CLUSTERS = 4096
"""Most NetVLAD clusters a config or bundle may ask for (the thesis uses 64): a bound that
keeps a garbled value from becoming a huge allocation."""


class NetVLAD(nn.Module):
    """NetVLAD pooling: ``(B, dim, h, w)`` feature maps -> ``(B, num_clusters * dim)``.

    Outputs are intra-normalised per cluster, then L2-normalised. ``alpha=None``
    derives alpha from the sampled features at :meth:`initialise`; a number fixes
    it. ``normalize_input`` L2-normalises each local feature first (as the
    reference implementation does). Until :meth:`initialise` has run the centroids
    are random and the buffer ``initialised`` (saved in the state dict) is False.
    """

    name: ClassVar[str] = "netvlad"
    alpha: Tensor  # buffers
    initialised: Tensor

    def __init__(
        self,
        num_clusters: int = 64,
        *,
        dim: int,
        alpha: float | None = None,
        normalize_input: bool = True,
    ) -> None:
        super().__init__()
        self.num_clusters, self.dim = num_clusters, dim
        self.fixed_alpha, self.normalize_input = alpha, normalize_input
        # uniform [0, 1), as torch.rand draws it, through an initialiser (a bundle skips it)
        self.centroids = nn.Parameter(nn.init.uniform_(torch.empty(num_clusters, dim)))
        self.assignment = nn.Conv2d(dim, num_clusters, kernel_size=1, bias=True)
        self.register_buffer("alpha", torch.tensor(math.nan if alpha is None else float(alpha)))
        self.register_buffer("initialised", torch.tensor(False))

    @property
    def output_dim(self) -> int:
        return self.num_clusters * self.dim

    @torch.no_grad()
    def initialise(
        self, centroids: Tensor, local_features: Tensor | None = None, alpha: float | None = None
    ) -> None:
        """Set the centroids ``(K, D)`` and the soft assignment ``w_k = 2 alpha c_k / ||c_k||``,
        ``b_k = -alpha`` (the paper's form with unit-norm directions, as in the reference
        vladv1); alpha from :func:`soft_assignment_alpha` on ``local_features`` ``(N, D)``
        unless fixed at construction or given (e.g. restored from a centroid cache).
        Residuals use the raw centroids."""
        if tuple(centroids.shape) != (self.num_clusters, self.dim):
            raise SemlocInputError(
                f"NetVLAD centroids: expected shape {(self.num_clusters, self.dim)}, "
                f"got {tuple(centroids.shape)}"
            )
        alpha = self.fixed_alpha if alpha is None else alpha
        if alpha is None:
            if local_features is None:
                raise SemlocInputError("NetVLAD.initialise needs local_features to derive alpha")
            alpha = soft_assignment_alpha(centroids, local_features)
        centroids = centroids.to(self.centroids)
        self.centroids.copy_(centroids)
        self.assignment.weight.copy_(2 * alpha * F.normalize(centroids, dim=1)[:, :, None, None])
        assert self.assignment.bias is not None  # built with bias=True
        self.assignment.bias.fill_(-alpha)
        self.alpha.fill_(alpha)
        self.initialised.fill_(True)

    def forward(self, x: Tensor) -> Tensor:
        if self.normalize_input:
            x = F.normalize(x, dim=1)
        soft = F.softmax(self.assignment(x).flatten(2), dim=1)  # (B, K, N)
        features = x.flatten(2).transpose(1, 2)  # (B, N, D)
        # sum_i a_k(x_i) (x_i - c_k) = sum_i a_k(x_i) x_i - c_k sum_i a_k(x_i)
        vlad = soft @ features - soft.sum(2, keepdim=True) * self.centroids  # (B, K, D)
        return F.normalize(F.normalize(vlad, dim=2).flatten(1), dim=1)


def kmeans_centroids(features: Tensor, k: int, seed: int = 0, niter: int = 100) -> Tensor:
    """``(k, D)`` k-means centroids of ``(N, D)`` features, deterministic for a seed.

    k-means++ seeding (scikit-learn) then ``niter`` Lloyd iterations with
    ``faiss.Kmeans`` (100 as in the reference implementation, which seeds at
    random; random seeding can leave two centroids in one cluster). faiss
    subsamples to 256 points per centroid when given more. Fewer than its 39 points per
    centroid are accepted without faiss's warning: that threshold only prints it.
    """
    import faiss
    from sklearn.cluster import kmeans_plusplus

    x = np.ascontiguousarray(features.detach().to("cpu", torch.float32).numpy())
    if x.ndim != 2 or len(x) < k:
        raise SemlocInputError(f"k-means with k={k} needs at least k features, got {x.shape}")
    seeds, _ = kmeans_plusplus(x, k, random_state=seed)
    kmeans = faiss.Kmeans(
        x.shape[1], k, niter=niter, seed=seed, verbose=False, min_points_per_centroid=1
    )
    kmeans.train(x, init_centroids=np.ascontiguousarray(seeds, dtype=np.float32))
    assert kmeans.centroids is not None  # set by train()
    return torch.from_numpy(kmeans.centroids.copy())


def sample_local_features(
    backbone: nn.Module,
    batches: Iterable[object],
    per_image: int = 100,
    max_images: int = 500,
    seed: int = 0,
) -> Tensor:
    """L2-normalised local features ``(N, D)``: ``per_image`` random positions of the
    feature maps of the first ``max_images`` images (50,000 features by default, as in
    the reference NetVLAD clustering step).

    ``batches`` yields image tensors (or mappings with ``"image"`` / tuples whose
    first item is the images); they are moved to the backbone's device and run in
    eval mode without gradients. Positions are drawn with a seeded generator.
    """
    generator = torch.Generator().manual_seed(seed)
    samples: list[Tensor] = []
    seen = 0
    with evaluation_mode(backbone) as device:
        for batch in batches:
            images = batch_images(batch)[: max_images - seen]
            maps = F.normalize(backbone(images.to(device)), dim=1).flatten(2).transpose(1, 2)
            for positions in maps.float().cpu():  # (h * w, D) per image
                pick = torch.randperm(len(positions), generator=generator)[:per_image]
                samples.append(positions[pick])
            seen += len(images)
            if seen >= max_images:
                break
    if not samples:
        raise SemlocInputError("sample_local_features: the image loader yielded no images")
    return torch.cat(samples)


def aggregator_size(aggregator: nn.Module, field: str) -> Any:
    """An aggregator's ``name`` (str), ``dim`` or ``output_dim`` (int): the fields every
    aggregator module has (``nn.Module`` attributes are untyped to mypy)."""
    value = getattr(aggregator, field)
    return str(value) if field == "name" else int(value)


class PlaceRecognitionNet(nn.Module):
    """Backbone -> aggregator -> optional PCA(+whitening): images ``(B, 3, H, W)`` ->
    L2-normalised global descriptors ``(B, descriptor_dim)`` (LD on RGB, SD on
    colour-coded segmentations: same network, thesis 3.4.1 / 3.4.2).

    The aggregator is NetVLAD (the thesis) or one of :mod:`semloc.models.aggregators`
    (GeM, MixVPR, BoQ): a module with ``name``, ``dim`` (input channels) and
    ``output_dim``. It is registered under its ``name``, so the state-dict keys are
    ``netvlad.*`` for NetVLAD as they always were (checkpoints and zoo bundles load
    unchanged) and ``gem.*``, ``mixvpr.*``, ``boq.*`` for the others.
    """

    netvlad: NetVLAD  # the submodule of that name, when the aggregator is NetVLAD

    def __init__(
        self, backbone: nn.Module, aggregator: nn.Module, projection: PCAProjection | None = None
    ) -> None:
        super().__init__()
        name, dim = aggregator_size(aggregator, "name"), aggregator_size(aggregator, "dim")
        channels = getattr(backbone, "out_channels", dim)
        if channels != dim:
            raise SemlocInputError(
                f"{name} dim {dim} does not match the backbone's {channels} channels"
            )
        output_dim = aggregator_size(aggregator, "output_dim")
        if projection is not None and projection.d_in != output_dim:
            raise SemlocInputError(
                f"PCA input dim {projection.d_in} does not match {name}'s {output_dim}"
            )
        self.backbone = backbone
        self.add_module(name, aggregator)
        self.aggregator_name = name
        self.projection = projection

    @property
    def aggregator(self) -> nn.Module:
        """The pooling layer (NetVLAD, GeM, MixVPR or BoQ)."""
        return self._modules[self.aggregator_name]  # type: ignore[return-value]  # set in init

    @property
    def aggregator_dim(self) -> int:
        """The aggregator's output size (before any projection)."""
        return aggregator_size(self.aggregator, "output_dim")

    @property
    def descriptor_dim(self) -> int:
        return self.projection.d_out if self.projection is not None else self.aggregator_dim

    def forward(self, images: Tensor) -> Tensor:
        return self.head(self.backbone(images))

    def head(self, features: Tensor) -> Tensor:
        """The aggregator (and the projection) on the backbone's local features."""
        descriptors = self.aggregator(features)
        return self.projection(descriptors) if self.projection is not None else descriptors

    def check_initialised(self, allow_uninitialised: bool = False) -> None:
        """Refuse to train or extract with random NetVLAD centroids unless explicitly
        allowed (the other aggregators need no clustering step)."""
        aggregator = self.aggregator
        if not isinstance(aggregator, NetVLAD) or allow_uninitialised:
            return
        if not bool(aggregator.initialised):
            raise SemlocInputError(
                "NetVLAD centroids are not initialised: run the clustering step "
                "(sample_local_features -> kmeans_centroids -> NetVLAD.initialise) "
                "or set allow_uninitialised"
            )
