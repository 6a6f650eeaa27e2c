import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from sklearn.decomposition import PCA

from semloc.errors import SemlocInputError
from semloc.hardware import this_cpu
from semloc.models import (
    NetVLAD,
    PlaceRecognitionNet,
    build_backbone,
    fit_pca,
    kmeans_centroids,
    sample_local_features,
    soft_assignment_alpha,
)
from semloc.models.inference import evaluation_mode, inference_mode, inference_runner
from semloc.models.inference_plan import CPU_CANDIDATES, CUDA_PLAN, PLAIN, InferencePlan


def _initialised(k: int = 4, dim: int = 8, seed: int = 0) -> NetVLAD:
    g = torch.Generator().manual_seed(seed)
    layer = NetVLAD(k, dim=dim)
    layer.initialise(torch.randn(k, dim, generator=g), torch.randn(50, dim, generator=g))
    return layer


# ----------------------------------------------------------------------------- NetVLAD


def test_output_is_intra_and_globally_l2_normalised():
    layer = _initialised()
    out = layer(torch.randn(3, 8, 5, 6))
    assert out.shape == (3, 32) and layer.output_dim == 32
    torch.testing.assert_close(out.norm(dim=1), torch.ones(3))
    # every cluster block was unit-norm before the global normalisation: 1/sqrt(K) after it
    torch.testing.assert_close(out.view(3, 4, 8).norm(dim=2), torch.full((3, 4), 0.5))


def test_forward_is_the_residual_sum_of_a_distance_softmax():
    layer = _initialised()
    x = torch.randn(2, 8, 3, 4)
    unit = F.normalize(x, dim=1).flatten(2).transpose(1, 2)  # (B, N, D)
    c_hat = F.normalize(layer.centroids.detach(), dim=1)
    # at init a_k(x_i) = softmax_k(-alpha ||x_i - c_hat_k||^2) (paper form, Eq. in Sec. 3.4.1)
    a = torch.softmax(-layer.alpha * torch.cdist(unit, c_hat).pow(2), dim=2)  # (B, N, K)
    vlad = torch.stack(
        [
            torch.stack(
                [(a[b, :, k, None] * (unit[b] - layer.centroids[k])).sum(0) for k in range(4)]
            )
            for b in range(2)
        ]
    )
    expected = F.normalize(F.normalize(vlad, dim=2).flatten(1), dim=1)
    torch.testing.assert_close(layer(x), expected, rtol=1e-4, atol=1e-5)


def test_alpha_on_a_hand_made_case():
    centroids = torch.tensor([[1.0, 0.0], [0.0, 2.0]])  # directions e1, e2
    features = torch.tensor([[3.0, 0.0], [0.6, 0.8]])
    # normalised dots (nearest, second): (1, 0) and (0.8, 0.6): gaps 1 and 0.2, mean 0.6
    # reference alpha = ln(100) / 0.6 = 7.675; logits 2 alpha c.x carry a factor 2 -> half
    alpha = soft_assignment_alpha(centroids, features)
    assert alpha == pytest.approx(math.log(100) / 0.6 / 2)
    layer = NetVLAD(2, dim=2)
    layer.initialise(centroids, features)
    with torch.no_grad():
        logits = layer.assignment(F.normalize(features, dim=1)[:, :, None, None])
    gaps = logits[:, 0, 0, 0] - logits[:, 1, 0, 0]
    # on average the nearest centroid gets 100 x the weight of the second: mean log-ratio ln 100
    assert float(gaps.abs().mean()) == pytest.approx(math.log(100), rel=1e-5)
    assert float(layer.alpha) == pytest.approx(alpha)


def test_fixed_alpha_needs_no_features_and_initialised_is_saved():
    layer = NetVLAD(3, dim=4, alpha=10.0)
    assert not bool(layer.initialised)
    layer.initialise(torch.eye(3, 4))
    assert float(layer.alpha) == 10.0
    restored = NetVLAD(3, dim=4)
    restored.load_state_dict(layer.state_dict())
    assert bool(restored.initialised) and float(restored.alpha) == 10.0
    with pytest.raises(SemlocInputError, match="needs local_features"):
        NetVLAD(3, dim=4).initialise(torch.eye(3, 4))
    with pytest.raises(SemlocInputError, match="expected shape"):
        layer.initialise(torch.eye(2, 4))


def test_kmeans_finds_k_distinct_centroids_deterministically():
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(5, 16)) * 10
    points = np.concatenate([c + rng.normal(size=(60, 16)) * 0.1 for c in centres])
    features = torch.from_numpy(points).float()
    first = kmeans_centroids(features, 5, seed=3)
    assert first.shape == (5, 16)
    assert torch.equal(first, kmeans_centroids(features, 5, seed=3))
    # each true centre has exactly one centroid next to it
    nearest = torch.cdist(torch.from_numpy(centres).float(), first).argmin(1)
    assert sorted(nearest.tolist()) == list(range(5))
    assert torch.cdist(torch.from_numpy(centres).float(), first).min(1).values.max() < 0.1
    with pytest.raises(SemlocInputError, match="at least k"):
        kmeans_centroids(features[:3], 5)


def test_sample_local_features_and_clustering_initialise_the_network():
    backbone = build_backbone("alexnet", pretrained=None).train()
    g = torch.Generator().manual_seed(0)
    # dict batches with 2 images each; 64x64 -> 3x3 conv5 positions per image
    batches = [{"image": torch.rand(2, 3, 64, 64, generator=g)} for _ in range(3)]
    features = sample_local_features(backbone, batches, per_image=5, max_images=5, seed=1)
    assert features.shape == (25, 256)
    torch.testing.assert_close(features.norm(dim=1), torch.ones(25))
    assert backbone.training  # mode restored
    assert torch.equal(features, sample_local_features(backbone, batches, 5, 5, seed=1))

    net = PlaceRecognitionNet(backbone, NetVLAD(4, dim=256))
    with pytest.raises(SemlocInputError, match="NetVLAD centroids are not initialised"):
        net.check_initialised()
    net.check_initialised(allow_uninitialised=True)
    net.netvlad.initialise(kmeans_centroids(features, 4), features)
    net.check_initialised()
    assert net(torch.rand(2, 3, 64, 64)).shape == (2, net.descriptor_dim) == (2, 1024)


def test_mismatched_parts_are_refused():
    with pytest.raises(SemlocInputError, match="does not match the backbone's 256 channels"):
        PlaceRecognitionNet(build_backbone("alexnet", pretrained=None), NetVLAD(4, dim=512))


# ----------------------------------------------------------------------------- PCA


def _anisotropic(n: int, d: int, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    scales = np.linspace(3.0, 0.1, d)
    rotation, _ = np.linalg.qr(rng.normal(size=(d, d)))
    return torch.from_numpy((rng.normal(size=(n, d)) * scales) @ rotation.T + 5.0)


def test_pca_matches_sklearn_and_orders_variance():
    x = _anisotropic(300, 20)
    pca = fit_pca(x, 6, whiten=False)
    reference = PCA(6).fit(x.numpy())
    np.testing.assert_allclose(pca.eigenvalues.numpy(), reference.explained_variance_, rtol=1e-4)
    # same directions up to sign
    cosines = (pca.components.double() @ torch.from_numpy(reference.components_).T).abs()
    np.testing.assert_allclose(cosines.diagonal().numpy(), 1.0, rtol=1e-5)
    projected = pca.transform(x.float())
    variances = projected.var(0)
    assert torch.all(variances[:-1] >= variances[1:])
    torch.testing.assert_close(variances, pca.eigenvalues, rtol=1e-3, atol=1e-6)
    torch.testing.assert_close(pca(x.float()).norm(dim=1), torch.ones(300))


def test_whitening_gives_unit_variance():
    x = _anisotropic(400, 12)
    whitened = fit_pca(x, 8, whiten=True).transform(x.float())
    torch.testing.assert_close(whitened.var(0), torch.ones(8), rtol=1e-3, atol=1e-3)
    torch.testing.assert_close(whitened.mean(0), torch.zeros(8), rtol=0, atol=1e-3)


def test_gram_path_equals_covariance_path():
    x = _anisotropic(30, 50)  # N < D: "auto" picks the Gram matrix
    gram, auto = fit_pca(x, 10, method="gram"), fit_pca(x, 10)
    covariance = fit_pca(x, 10, method="covariance")
    for a, b in ((gram, covariance), (auto, gram)):
        torch.testing.assert_close(a.components, b.components, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(a.eigenvalues, b.eigenvalues, rtol=1e-4, atol=1e-7)
    torch.testing.assert_close(gram(x.float()), covariance(x.float()), rtol=1e-4, atol=1e-5)


def test_pca_dimension_errors_and_state_dict():
    x = _anisotropic(30, 50)
    with pytest.raises(SemlocInputError, match=r"min\(N - 1, D\) = 29"):
        fit_pca(x, 30)
    with pytest.raises(SemlocInputError, match="span only 1 dimensions"):
        fit_pca(torch.ones(10, 1) * torch.randn(1, 5) + torch.arange(10.0)[:, None], 3)

    backbone = build_backbone("alexnet", pretrained=None)
    layer = NetVLAD(2, dim=256, alpha=1.0)
    layer.initialise(torch.randn(2, 256))
    projection = fit_pca(torch.randn(20, 512), 8)
    net = PlaceRecognitionNet(backbone, layer, projection)
    assert net.descriptor_dim == 8
    assert {"projection.mean", "projection.components", "projection.eigenvalues"} <= set(
        net.state_dict()
    )
    out = net.eval()(torch.rand(2, 3, 64, 64))
    torch.testing.assert_close(out.norm(dim=1), torch.ones(2))


# ----------------------------------------------------------------------------- inference
def _small_net() -> PlaceRecognitionNet:
    torch.manual_seed(0)
    backbone = build_backbone("mobilenet_v2", pretrained=None)
    net = PlaceRecognitionNet(backbone, NetVLAD(4, dim=backbone.out_channels))
    features = torch.randn(40, backbone.out_channels)
    net.netvlad.initialise(kmeans_centroids(features, 4), features)
    return net.train()


def test_every_inference_plan_gives_the_fp32_descriptors_and_leaves_the_model_alone():
    net = _small_net()
    images = torch.rand(40, 3, 64, 80, generator=torch.Generator().manual_seed(1))
    before = {name: p.clone() for name, p in net.state_dict().items()}
    with evaluation_mode(net):
        plain = net(images)
    folded = InferencePlan(channels_last=True, fold_batch_norm=True).network(net)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    assert folded.netvlad.assignment.weight.is_contiguous(memory_format=torch.channels_last)
    for plan in (*CPU_CANDIDATES, CUDA_PLAN):
        got = inference_runner(net, plan=plan)(images)
        torch.testing.assert_close(got, plain, rtol=0, atol=1e-6, msg=plan.name)
        if plan.fold_batch_norm:  # folding rounds differently: a real other path
            assert not torch.equal(got, plain), plan.name
    with inference_mode(net) as run:  # the plan chosen for this machine
        torch.testing.assert_close(run(images), plain, rtol=0, atol=1e-6)
    assert net.training and all(p.is_contiguous() for p in net.parameters())
    assert all(torch.equal(before[n], p) for n, p in net.state_dict().items())
    with inference_mode(net, optimised=False) as run:
        assert torch.equal(run(images), plain)
    with pytest.raises(SemlocInputError, match=r"precision must be one of fp32\|bf16"):
        inference_mode(net, precision="fp16").__enter__()  # type: ignore[arg-type]


def test_a_plan_cuts_a_batch_into_passes_of_its_pixels_in_its_layout():
    images = torch.rand(40, 3, 64, 80)
    passes = InferencePlan(channels_last=True, pixels_per_pass=18 * 64 * 80).passes(images)
    assert [len(p) for p in passes] == [18, 18, 4]
    assert all(p.is_contiguous(memory_format=torch.channels_last) for p in passes)
    assert [len(p) for p in PLAIN.passes(images)] == [40] and PLAIN.passes(images)[
        0
    ].is_contiguous()
    assert len(InferencePlan(pixels_per_pass=10).passes(images)) == 40  # at least one image


@pytest.mark.skipif(not this_cpu().native_bf16, reason="bf16 is refused without native bf16")
def test_bf16_inference_moves_the_descriptors_a_little():
    net = _small_net()
    images = torch.rand(8, 3, 64, 80, generator=torch.Generator().manual_seed(1))
    with evaluation_mode(net):
        plain = net(images)
    with inference_mode(net, precision="bf16") as run:
        approximate = run(images)
    assert approximate.dtype == torch.float32 and not torch.equal(approximate, plain)
    assert (approximate * plain).sum(dim=1).min() > 0.99  # both L2-normalised
