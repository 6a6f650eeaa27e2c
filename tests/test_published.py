"""The authors' MixVPR and BoQ ResNet-50 files, loaded by path onto semloc's modules.

The files are stood in for by state dicts of the same key layout, made here: torchvision's
ResNet-50 tensors under the authors' backbone names, and aggregator tensors under theirs.
"""

import math

import pytest
import torch
import torch.nn.functional as F
import torchvision

from semloc.errors import SemlocInputError
from semloc.models.published import load_published, read_published

torch.manual_seed(0)


@pytest.fixture(scope="module")
def resnet50_layers() -> dict[str, torch.Tensor]:
    """A random torchvision ResNet-50's tensors up to layer3 (what both models keep)."""
    state = torchvision.models.resnet50().state_dict()
    return {k: v for k, v in state.items() if not k.startswith(("layer4", "fc"))}


def _mixvpr_file(resnet50_layers, side=4, depth=2, out_channels=8, out_rows=2, ratio=2):
    n = side * side
    state = {f"backbone.model.{k}": v for k, v in resnet50_layers.items()}
    for i in range(depth):
        state[f"aggregator.mix.{i}.mix.0.weight"] = 1 + 0.1 * torch.randn(n)  # LayerNorm
        state[f"aggregator.mix.{i}.mix.0.bias"] = 0.1 * torch.randn(n)
        state[f"aggregator.mix.{i}.mix.1.weight"] = torch.randn(ratio * n, n) / n
        state[f"aggregator.mix.{i}.mix.1.bias"] = 0.1 * torch.randn(ratio * n)
        state[f"aggregator.mix.{i}.mix.3.weight"] = torch.randn(n, ratio * n) / n
        state[f"aggregator.mix.{i}.mix.3.bias"] = 0.1 * torch.randn(n)
    state["aggregator.channel_proj.weight"] = torch.randn(out_channels, 1024) / 32
    state["aggregator.channel_proj.bias"] = 0.1 * torch.randn(out_channels)
    state["aggregator.row_proj.weight"] = torch.randn(out_rows, n) / n
    return state


def _with_prefix(prefix: str, module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {f"{prefix}.{k}": v for k, v in module.state_dict().items()}


def _boq_file(resnet50_layers, d=64, queries=3, layers=2, row_dim=2):
    backbone = {"conv1": 0, "bn1": 1, "layer1": 4, "layer2": 5, "layer3": 6}
    state = {}
    for key, value in resnet50_layers.items():
        top, rest = key.split(".", 1)
        state[f"backbone.net.{backbone[top]}.{rest}"] = value
    state |= _with_prefix("aggregator.proj_c", torch.nn.Conv2d(1024, d, 3, padding=1))
    state |= _with_prefix("aggregator.norm_input", torch.nn.LayerNorm(d))
    for i in range(layers):
        block = f"aggregator.boqs.{i}"
        encoder = torch.nn.TransformerEncoderLayer(d, 1, 4 * d, dropout=0.0, batch_first=True)
        state |= _with_prefix(f"{block}.encoder", encoder)
        state[f"{block}.queries"] = torch.randn(1, queries, d)
        state |= _with_prefix(f"{block}.self_attn", torch.nn.MultiheadAttention(d, 1))
        state |= _with_prefix(f"{block}.norm_q", torch.nn.LayerNorm(d))
        state |= _with_prefix(f"{block}.cross_attn", torch.nn.MultiheadAttention(d, 1))
        state |= _with_prefix(f"{block}.norm_out", torch.nn.LayerNorm(d))
    state |= _with_prefix("aggregator.fc", torch.nn.Linear(layers * queries, row_dim))
    return state


def test_a_mixvpr_file_gives_the_authors_computation(resnet50_layers, tmp_path):
    state = _mixvpr_file(resnet50_layers)
    torch.save(state, tmp_path / "mixvpr.ckpt")
    net = load_published(tmp_path / "mixvpr.ckpt", "mixvpr")
    assert net.mixvpr.grid == (4, 4) and len(net.mixvpr.mixer) == 2
    assert net.descriptor_dim == 16  # 8 channels x 2 rows

    images = torch.rand(1, 3, 64, 64)  # a 4 x 4 map after layer3 (stride 16)
    resnet = torchvision.models.resnet50().eval()
    resnet.load_state_dict(resnet50_layers, strict=False)
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    with torch.no_grad():
        x = (images - mean) / std
        for name in ("conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3"):
            x = getattr(resnet, name)(x)
        x = x.flatten(2)  # (1, 1024, 16): the authors mix each channel's flattened map
        for i in range(2):
            mix = {k.rsplit("mix.", 1)[1]: v for k, v in state.items() if f"mix.{i}.mix." in k}
            h = F.layer_norm(x, (16,), mix["0.weight"], mix["0.bias"])
            h = F.relu(F.linear(h, mix["1.weight"], mix["1.bias"]))
            x = x + F.linear(h, mix["3.weight"], mix["3.bias"])
        x = F.linear(
            x.transpose(1, 2),
            state["aggregator.channel_proj.weight"],
            state["aggregator.channel_proj.bias"],
        )
        x = F.linear(x.transpose(1, 2), state["aggregator.row_proj.weight"])
        expected = F.normalize(x.flatten(1), dim=1)
        torch.testing.assert_close(net(images), expected, atol=1e-4, rtol=1e-4)


def test_a_boq_file_puts_every_tensor_in_its_place(resnet50_layers, tmp_path):
    state = _boq_file(resnet50_layers)
    torch.save({"state_dict": state, "epoch": 3}, tmp_path / "boq.ckpt")  # Lightning-wrapped
    net = load_published(tmp_path / "boq.ckpt", "boq")
    ours = net.state_dict()
    pairs = {
        "backbone.net.4.0.conv1.weight": "backbone.layer1.0.conv1.weight",
        "aggregator.proj_c.weight": "boq.input_projection.weight",
        "aggregator.boqs.1.queries": "boq.blocks.1.queries",
        "aggregator.boqs.0.self_attn.in_proj_weight": "boq.blocks.0.query_attention.in_proj_weight",
        "aggregator.boqs.1.cross_attn.out_proj.bias": "boq.blocks.1.cross_attention.out_proj.bias",
        "aggregator.boqs.0.encoder.linear1.weight": "boq.blocks.0.encoder.linear1.weight",
        "aggregator.boqs.1.norm_out.weight": "boq.blocks.1.output_norm.weight",
        "aggregator.fc.weight": "boq.row_projection.weight",
    }
    for theirs, mine in pairs.items():
        assert torch.equal(ours[mine], state[theirs]), theirs
    assert len(ours) == len(state)  # every tensor of the file has its place, and only those
    assert net.boq.blocks[0].cross_attention.num_heads == 1  # the authors' d // 64
    with torch.no_grad():
        out = net(torch.rand(2, 3, 48, 64))
    assert out.shape == (2, 64 * 2) and math.isclose(float(out[0].norm()), 1.0, rel_tol=1e-5)


def test_a_file_of_another_layout_is_one_line_naming_file_and_key(resnet50_layers, tmp_path):
    state = _mixvpr_file(resnet50_layers)
    state["aggregator.channel_proj.weight"] = torch.zeros(8, 512)  # a ResNet-18 cut's width
    torch.save(state, tmp_path / "narrow.ckpt")
    with pytest.raises(SemlocInputError) as error:
        load_published(tmp_path / "narrow.ckpt", "mixvpr")
    message = str(error.value)
    assert str(tmp_path / "narrow.ckpt") in message and "\n" not in message
    assert "aggregator.channel_proj.weight (semloc mixvpr.channel_projection.weight)" in message
    assert "(8, 512) in the file, (8, 1024) in the model" in message

    boq = _boq_file(resnet50_layers)
    boq["aggregator.extra.weight"] = torch.zeros(1)
    torch.save(boq, tmp_path / "extra.pth")
    with pytest.raises(SemlocInputError, match="aggregator.extra.weight is not a key of the"):
        read_published(tmp_path / "extra.pth", "boq")
    del boq["aggregator.extra.weight"], boq["backbone.net.6.0.bn1.weight"]
    torch.save(boq, tmp_path / "missing.pth")
    with pytest.raises(SemlocInputError, match=r"missing.pth: no tensor for backbone.layer3.0.bn1"):
        load_published(tmp_path / "missing.pth", "boq")
    with pytest.raises(SemlocInputError, match="expected one of mixvpr, boq"):
        read_published(tmp_path / "missing.pth", "salad")


def test_a_training_module_starts_from_a_published_file(resnet50_layers, tmp_path):
    from semloc.tasks.place_recognition import PlaceRecognitionModule

    state = _mixvpr_file(resnet50_layers, depth=1, out_channels=4, out_rows=1, ratio=1)
    torch.save(state, tmp_path / "mixvpr.ckpt")
    arguments = {"grid": [4, 4], "out_channels": 4, "out_rows": 1, "mix_depth": 1}
    module = PlaceRecognitionModule(
        backbone="resnet50", pretrained=None, aggregator="mixvpr", aggregator_args=arguments,
        published_weights=str(tmp_path / "mixvpr.ckpt"), loss="multi_similarity",
    )  # fmt: skip
    assert torch.equal(module.net.mixvpr.row_projection.weight, state["aggregator.row_proj.weight"])
    with pytest.raises(SemlocInputError, match=r"mixvpr.mixer.0.expand.weight\) is \(16, 16\)"):
        PlaceRecognitionModule(
            backbone="resnet50", pretrained=None, aggregator="mixvpr",
            aggregator_args={**arguments, "mlp_ratio": 2.0},
            published_weights=str(tmp_path / "mixvpr.ckpt"),
        )  # fmt: skip
    with pytest.raises(SemlocInputError, match="resnet50 backbone and that aggregator, not alex"):
        PlaceRecognitionModule(
            backbone="alexnet", pretrained=None, aggregator="gem",
            published_weights=str(tmp_path / "mixvpr.ckpt"),
        )  # fmt: skip
