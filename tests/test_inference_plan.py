"""The inference path chosen for the CPU: the choice from timings, calibration, the cache."""

import json
import logging

import pytest
import torch
from torch import nn

from semloc.errors import SemlocInputError
from semloc.models.inference import inference_runner
from semloc.models.inference_plan import (
    CPU_CANDIDATES,
    PASS_PIXELS,
    PLAIN,
    InferencePlan,
    cache_path,
    calibrate,
    chosen_plan,
    fastest,
    plan_key,
)

CL = InferencePlan(channels_last=True)
FOLDED = InferencePlan(fold_batch_norm=True)
CL_FOLDED = InferencePlan(channels_last=True, fold_batch_norm=True)
CL_FOLDED_SMALL = InferencePlan(True, True, PASS_PIXELS[0])


def seconds_of(images_per_s: dict[InferencePlan, float]) -> dict[InferencePlan, float]:
    return {plan: 1 / speed for plan, speed in images_per_s.items()}


def test_the_fastest_plan_is_chosen_on_either_cpu_of_issue_31():
    # MobileNetV2 + NetVLAD forward passes (images/s), benchmarks/results/extract.json
    amx = {PLAIN: 64.3, CL: 110.9, CL_FOLDED: 177.7, CL_FOLDED_SMALL: 221.4}
    assert fastest(seconds_of(amx)) == CL_FOLDED_SMALL
    avx2 = {PLAIN: 107.4, CL: 83.9, CL_FOLDED: 69.0, CL_FOLDED_SMALL: 60.9}
    assert fastest(seconds_of(avx2)) == PLAIN


def test_a_plan_must_beat_plain_by_the_margin_to_be_chosen():
    assert fastest({PLAIN: 1.0, FOLDED: 0.97}) == PLAIN  # 3 % is calibration noise
    assert fastest({PLAIN: 1.0, FOLDED: 0.94, CL: 0.5}) == CL
    assert fastest({PLAIN: 1.0, FOLDED: 0.97}, margin=0.0) == FOLDED
    with pytest.raises(ValueError, match="plain"):
        fastest({FOLDED: 0.5})


def _net() -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(
        nn.Conv2d(3, 8, 3), nn.BatchNorm2d(8), nn.ReLU(), nn.AdaptiveAvgPool2d(1), nn.Flatten()
    ).eval()


def test_calibration_times_every_candidate_and_leaves_the_network_alone():
    net = _net()
    before = [p.clone() for p in net.parameters()]
    seconds = calibrate(net, torch.rand(3, 3, 16, 20))
    assert set(seconds) == set(CPU_CANDIDATES) and all(s > 0 for s in seconds.values())
    assert all(torch.equal(a, b) for a, b in zip(before, net.parameters(), strict=True))


def test_the_choice_is_measured_once_per_machine_and_cached(monkeypatch, tmp_path):
    monkeypatch.setenv("SEMLOC_HOME", str(tmp_path))
    monkeypatch.setenv("SEMLOC_INFERENCE_PLAN", "auto")  # the suite's default is plain
    net, images = _net(), torch.rand(4, 3, 16, 20)
    plan = chosen_plan(net, images, "fp32")
    cached = json.loads(cache_path().read_text())["plans"]
    key = plan_key(net, images, "fp32")
    assert list(cached) == [key] and InferencePlan(**cached[key]["plan"]) == plan
    assert set(cached[key]["seconds"]) == {p.name for p in CPU_CANDIDATES}
    # another process finds the choice in the file (here: one written by hand)
    cached[key]["plan"] = {"channels_last": True, "fold_batch_norm": True, "pixels_per_pass": 640}
    monkeypatch.setenv("SEMLOC_HOME", str(tmp_path / "other"))
    (tmp_path / "other").mkdir()
    cache_path().write_text(json.dumps({"plans": cached}))
    assert chosen_plan(net, images, "fp32") == InferencePlan(True, True, 640)
    run = inference_runner(net)
    assert torch.allclose(run(images), net(images), atol=1e-6)
    # the key tells input shapes, precisions and architectures apart
    assert plan_key(net, torch.rand(1, 3, 16, 24), "fp32") != key
    assert plan_key(net, images, "bf16") != key
    assert plan_key(nn.Sequential(*list(net)[:3]), images, "fp32") != key


def test_a_corrupt_cache_is_ignored_with_a_warning_and_rewritten(monkeypatch, tmp_path, caplog):
    monkeypatch.setenv("SEMLOC_HOME", str(tmp_path))
    monkeypatch.setenv("SEMLOC_INFERENCE_PLAN", "auto")
    wrong = {"channels_last": "yes", "fold_batch_norm": True, "pixels_per_pass": None}
    garbage = (
        "{not json",
        json.dumps({"plans": {"k": {"plan": {"layout": 1}}}}),
        json.dumps({"plans": {"k": {"plan": wrong}}}),
    )
    for text, width in zip(garbage, (20, 24, 28), strict=True):  # a new key each time
        cache_path().write_text(text)
        with caplog.at_level(logging.WARNING, logger="semloc.models.inference_plan"):
            chosen_plan(_net(), torch.rand(2, 3, 16, width), "fp32")
        assert "unreadable inference-plan cache" in caplog.text
        plans = json.loads(cache_path().read_text())["plans"]
        assert len(plans) == 1 and "k" not in plans
        caplog.clear()


def test_the_plain_setting_skips_calibration_and_a_bad_one_is_one_line(monkeypatch, tmp_path):
    monkeypatch.setenv("SEMLOC_HOME", str(tmp_path))
    monkeypatch.setenv("SEMLOC_INFERENCE_PLAN", "plain")
    assert chosen_plan(_net(), torch.rand(2, 3, 16, 24), "fp32") == PLAIN
    assert not (tmp_path / "inference_plans.json").exists()  # nothing was measured
    monkeypatch.setenv("SEMLOC_INFERENCE_PLAN", "fast")
    with pytest.raises(SemlocInputError, match="SEMLOC_INFERENCE_PLAN: auto or plain"):
        chosen_plan(_net(), torch.rand(2, 3, 16, 24), "fp32")
