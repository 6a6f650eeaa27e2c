"""A step's descriptors with each distinct image once and the frozen prefix cached."""

import torch

from semloc.models.aggregators import build_place_recognition_net
from semloc.training.tuple_inputs import TupleInputs


def _setup(seed: int = 0):
    torch.manual_seed(seed)
    net = build_place_recognition_net("mobilenet_v2_stage5", None, "stage3", num_clusters=4)
    images = [{"image": torch.rand(3, 48, 64)} for _ in range(5)]
    datasets = {"query": images[:2], "database": images[2:]}
    rows = [("query", 0), ("query", 1), ("database", 0), ("database", 0), ("database", 2)]
    return net, datasets, rows


def _descriptors_and_grads(net, inputs, rows):
    net.zero_grad()
    out = inputs.descriptors(net, rows)
    out.pow(2).sum().backward()
    grads = [p.grad.clone() for p in net.parameters() if p.grad is not None]
    return out.detach(), grads


def test_the_frozen_prefix_cache_gives_the_plain_descriptors_and_gradients():
    net, datasets, rows = _setup()
    net.train()  # trainable batch norms on batch statistics, frozen ones in eval mode
    plain = _descriptors_and_grads(net, TupleInputs(datasets, 0, distinct=False), rows)
    cached_inputs = TupleInputs(datasets, 64, distinct=False)
    for _ in range(2):  # computed, then read from the cache
        cached = _descriptors_and_grads(net, cached_inputs, rows)
        torch.testing.assert_close(cached[0], plain[0], rtol=1e-5, atol=1e-6)
        for a, b in zip(cached[1], plain[1], strict=True):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    assert (cached_inputs.misses, cached_inputs.hits) == (4, 1 + 5)  # 4 distinct, 1 repeat
    assert len(plain[1]) > 0 and all(not p.requires_grad for p in net.backbone[0][:4].parameters())


def test_channels_last_steps_give_the_contiguous_descriptors_and_gradients():
    net, datasets, rows = _setup()
    net.train()
    plain = _descriptors_and_grads(net, TupleInputs(datasets, 64, distinct=True), rows)
    net.to(memory_format=torch.channels_last)
    fast = TupleInputs(datasets, 64, distinct=True, memory_format=torch.channels_last)
    for _ in range(2):  # computed, then read from the cache
        out, grads = _descriptors_and_grads(net, fast, rows)
        torch.testing.assert_close(out, plain[0], rtol=1e-5, atol=1e-6)
        for a, b in zip(grads, plain[1], strict=True):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_distinct_images_run_once_and_are_gathered_back():
    net, datasets, rows = _setup()
    net.eval()  # batch statistics aside, running an image once changes nothing
    every = TupleInputs(datasets, 0, distinct=False).descriptors(net, rows)
    seen = []
    hook = net.backbone.register_forward_pre_hook(lambda m, args: seen.append(len(args[0])))
    once = TupleInputs(datasets, 0, distinct=True).descriptors(net, rows)
    hook.remove()
    assert seen == [4]  # 5 rows, 4 distinct images
    torch.testing.assert_close(once, every, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(once[2], once[3])


def test_images_beyond_the_cache_cap_are_computed_each_time():
    net, datasets, rows = _setup()
    net.eval()
    capped = TupleInputs(datasets, 0, distinct=True)
    capped.cache_bytes = 1  # below one prefix: nothing is kept
    first = capped.descriptors(net, rows)
    torch.testing.assert_close(capped.descriptors(net, rows), first)
    assert capped.hits == 0 and capped.misses == 8 and not capped._prefixes
