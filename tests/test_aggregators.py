"""GeM, MixVPR and BoQ against hand computations on small tensors, and their registry."""

import math

import pytest
import torch
import torch.nn.functional as F

from semloc.errors import SemlocInputError
from semloc.models import (
    AGGREGATOR_NAMES,
    BoQ,
    GeM,
    MixVPR,
    NetVLAD,
    PlaceRecognitionNet,
    build_aggregator,
    build_backbone,
    build_place_recognition_net,
)

torch.manual_seed(0)


def test_gem_is_the_p_norm_mean_of_each_channel():
    x = torch.tensor([[[[1.0, 2.0], [3.0, 4.0]], [[0.0, -5.0], [2.0, 2.0]]]])  # (1, 2, 2, 2)
    gem = GeM(2, p=2.0)
    # channel 0: sqrt((1 + 4 + 9 + 16) / 4); channel 1: negatives clamp to eps ~ 0
    pooled = torch.tensor([math.sqrt(30 / 4), math.sqrt((0 + 0 + 4 + 4) / 4)])
    torch.testing.assert_close(gem(x)[0], pooled / pooled.norm(), atol=1e-6, rtol=1e-6)
    assert gem.output_dim == 2 and gem.p.requires_grad  # p is learnt
    # p = 1 is the mean, a large p tends to the max
    torch.testing.assert_close(GeM(2, p=1.0)(x[:, :1]), torch.ones(1, 1))
    positive = x[:, :1]
    pooled_1 = positive.mean()
    assert pooled_1 == 2.5
    big_p = positive.pow(60).mean().pow(1 / 60)
    assert 3.9 < float(big_p) <= 4.0


def test_gem_projects_to_the_asked_dimension():
    x = torch.rand(3, 5, 4, 6)
    gem = GeM(5, p=3.0, output_dim=7)
    pooled = x.pow(3).mean(dim=(2, 3)).pow(1 / 3)
    expected = F.normalize(pooled @ gem.projection.weight.T + gem.projection.bias, dim=1)
    torch.testing.assert_close(gem(x), expected)
    assert gem(x).shape == (3, 7) == (3, gem.output_dim)


def test_mixvpr_mixes_each_channel_over_the_map_then_projects_channels_and_rows():
    dim, grid, out_channels, out_rows = 3, (2, 3), 4, 2
    mix = MixVPR(dim, grid=grid, out_channels=out_channels, out_rows=out_rows, mix_depth=1)
    x = torch.randn(1, dim, *grid)
    rows = x[0].reshape(dim, 6)  # (C, N): one flattened map per channel
    layer = mix.mixer[0]
    assert (layer.expand.in_features, layer.expand.out_features) == (6, 6)  # mlp_ratio 1
    normed = (rows - rows.mean(1, keepdim=True)) / torch.sqrt(
        rows.var(1, unbiased=False, keepdim=True) + 1e-5
    )
    hidden = torch.relu(normed @ layer.expand.weight.T + layer.expand.bias)
    mixed = rows + hidden @ layer.shrink.weight.T + layer.shrink.bias  # (C, N)
    channels = mix.channel_projection.weight @ mixed + mix.channel_projection.bias[:, None]
    assert channels.shape == (out_channels, 6)
    matrix = channels @ mix.row_projection.weight.T  # (C', R): the row projection, no bias
    assert matrix.shape == (out_channels, out_rows) and mix.row_projection.bias is None
    expected = F.normalize(matrix.reshape(1, -1), dim=1)  # flattened channel by channel
    torch.testing.assert_close(mix(x), expected, atol=1e-5, rtol=1e-5)
    assert mix.output_dim == out_channels * out_rows == 8


def test_mixvpr_pools_a_map_of_another_size_to_its_grid():
    mix = MixVPR(3, grid=(2, 2), out_channels=4, out_rows=2, mix_depth=2, mlp_ratio=2.0)
    x = torch.randn(2, 3, 4, 6)
    torch.testing.assert_close(mix(x), mix(F.adaptive_avg_pool2d(x, (2, 2))))
    assert mix.mixer[0].expand.out_features == 8  # mlp_ratio 2 of 4 positions


def _attention(q, k, v, mha):
    """One-head attention by hand from a MultiheadAttention's weights."""
    wq, wk, wv = mha.in_proj_weight.chunk(3)
    bq, bk, bv = mha.in_proj_bias.chunk(3)
    queries, keys, values = q @ wq.T + bq, k @ wk.T + bk, v @ wv.T + bv
    weights = torch.softmax(queries @ keys.T / math.sqrt(q.shape[-1]), dim=-1)
    return (weights @ values) @ mha.out_proj.weight.T + mha.out_proj.bias, weights


def _layer_norm(x, norm):
    mean, var = x.mean(-1, keepdim=True), x.var(-1, unbiased=False, keepdim=True)
    return (x - mean) / torch.sqrt(var + norm.eps) * norm.weight + norm.bias


def test_boq_queries_attend_over_the_feature_map():
    dim, d, n_queries, row_dim = 3, 4, 2, 3
    boq = BoQ(dim, proj_channels=d, num_queries=n_queries, num_layers=1, row_dim=row_dim).eval()
    assert boq.blocks[0].cross_attention.num_heads == 1  # d // 64, at least one
    x = torch.randn(1, dim, 2, 3)
    with torch.no_grad():
        tokens = _layer_norm(boq.input_projection(x).flatten(2).transpose(1, 2), boq.input_norm)
        block = boq.blocks[0]
        tokens = block.encoder(tokens)[0]  # (N, d): the encoder layer is torch's
        q = block.queries[0]  # (Q, d), learnt
        q = _layer_norm(q + _attention(q, q, q, block.query_attention)[0], block.query_norm)
        pooled, weights = _attention(q, tokens, tokens, block.cross_attention)
        assert weights.shape == (n_queries, 6)  # each query weighs the 2 x 3 map positions
        torch.testing.assert_close(weights.sum(1), torch.ones(n_queries))
        out = _layer_norm(pooled, block.output_norm)  # (Q, d)
        matrix = out.T @ boq.row_projection.weight.T + boq.row_projection.bias  # (d, row_dim)
        expected = F.normalize(matrix.reshape(1, -1), dim=1)
        torch.testing.assert_close(boq(x), expected, atol=1e-5, rtol=1e-5)
    assert boq.output_dim == d * row_dim == 12


def test_boq_stacks_the_queries_of_every_block():
    boq = BoQ(8, proj_channels=128, num_queries=5, num_layers=3, row_dim=2)
    assert boq.row_projection.in_features == 15
    assert boq.blocks[0].cross_attention.num_heads == 2  # 128 // 64
    assert boq(torch.randn(2, 8, 3, 5)).shape == (2, 256)


@pytest.mark.parametrize("backbone", ["alexnet", "mobilenet_v2_stage5", "resnet18"])
@pytest.mark.parametrize(
    ("aggregator", "arguments", "dim"),
    [
        ("gem", {"output_dim": 24}, 24),
        ("mixvpr", {"grid": [3, 4], "out_channels": 16, "out_rows": 2, "mix_depth": 1}, 32),
        ("boq", {"proj_channels": 64, "num_queries": 4, "num_layers": 1, "row_dim": 2}, 128),
    ],
)
def test_every_aggregator_sits_on_any_backbone(backbone, aggregator, arguments, dim):
    net = build_place_recognition_net(
        backbone, aggregator=aggregator, aggregator_args=arguments
    ).eval()
    with torch.no_grad():
        out = net(torch.rand(2, 3, 96, 128))
    assert out.shape == (2, dim) == (2, net.descriptor_dim)
    torch.testing.assert_close(out.norm(dim=1), torch.ones(2))
    assert net.aggregator_name == aggregator
    assert all(k.startswith(("backbone.", f"{aggregator}.")) for k in net.state_dict())


def test_netvlad_stays_the_default_with_its_state_dict_keys():
    net = build_place_recognition_net("alexnet", num_clusters=4)
    assert isinstance(net.aggregator, NetVLAD) and net.netvlad is net.aggregator
    assert {"netvlad.centroids", "netvlad.assignment.weight", "netvlad.initialised"} <= set(
        net.state_dict()
    )
    assert AGGREGATOR_NAMES[0] == "netvlad"


def test_bad_aggregator_arguments_are_one_line_errors():
    with pytest.raises(SemlocInputError, match="unknown aggregator 'salad'; valid: netvlad"):
        build_aggregator("salad", 8)
    with pytest.raises(SemlocInputError, match=r"aggregator_args.rows: not an argument of mixvpr"):
        build_aggregator("mixvpr", 8, {"rows": 4})
    with pytest.raises(SemlocInputError, match=r"aggregator_args.output_dim: expected null or an"):
        build_aggregator("gem", 8, {"output_dim": 0})
    with pytest.raises(SemlocInputError, match=r"heads: 3 heads do not divide proj_channels 64"):
        build_aggregator("boq", 8, {"proj_channels": 64, "heads": 3})
    with pytest.raises(SemlocInputError, match="gem dim 8 does not match the backbone's 256"):
        PlaceRecognitionNet(build_backbone("alexnet", None), GeM(8))


def test_the_module_checks_its_aggregator_and_loss_fields():
    from semloc.tasks.place_recognition import PlaceRecognitionModule

    with pytest.raises(SemlocInputError, match="model.init_args.aggregator: expected one of"):
        PlaceRecognitionModule(backbone="alexnet", pretrained=None, aggregator="salad")
    with pytest.raises(SemlocInputError, match=r"model.init_args.aggregator_args.out_rows: exp"):
        PlaceRecognitionModule(
            backbone="alexnet", pretrained=None, aggregator="mixvpr",
            aggregator_args={"out_rows": 0},
        )  # fmt: skip
    with pytest.raises(SemlocInputError, match=r"model.init_args.ms_base: expected a number in"):
        PlaceRecognitionModule(backbone="alexnet", pretrained=None, ms_base=2.0)
    with pytest.raises(SemlocInputError, match="model.init_args.loss: expected one of"):
        PlaceRecognitionModule(backbone="alexnet", pretrained=None, loss="contrastive")


@pytest.mark.parametrize(
    ("aggregator", "arguments"),
    [
        ("gem", {"output_dim": 16}),
        ("mixvpr", {"grid": [2, 3], "out_channels": 8, "out_rows": 2, "mix_depth": 2}),
        ("boq", {"proj_channels": 64, "num_queries": 4, "num_layers": 2, "row_dim": 2}),
    ],
)
def test_a_zoo_bundle_holds_any_aggregator(aggregator, arguments, tmp_path):
    from semloc.models.inference import inference_mode
    from semloc.zoo.export import export_network
    from semloc.zoo.model import load_model_bundle

    net = build_place_recognition_net(
        "mobilenet_v2_stage5", aggregator=aggregator, aggregator_args=arguments
    )
    export_network(net, tmp_path / "bundle", image_size=(48, 64))
    model = load_model_bundle(tmp_path / "bundle")
    assert model.net.aggregator_name == aggregator and model.descriptor_dim == net.descriptor_dim
    batch = torch.rand(3, 3, 48, 64)
    with inference_mode(net) as run:
        torch.testing.assert_close(model.describe(batch), run(batch))
