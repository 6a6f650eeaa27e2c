"""Which inference path is fastest on this machine: the candidates, the choice, the cache.

An inference path (:class:`InferencePlan`) is a memory layout, BatchNorm folded or not,
and how many pixels go through the network at once. Which is fastest depends on the
CPU: on an Intel CPU with AMX, channels-last with folded BatchNorm in passes of 16
images gave MobileNetV2 + NetVLAD 3.4x the forward passes of the plain network; on a
2-core AVX2 AMD EPYC every one of those changes was a slowdown (the default path 43 %
slower than plain, issue 31), while DeepLabV3+ gained from the folded copy on both.
So no rule fixed in advance holds: on the CPU, the first batch of a network calibrates
(:func:`calibrate`: a few forward passes of every candidate on that batch's images) and
the fastest candidate is kept, the plain network unless another beats it by
:data:`MARGIN` (:func:`fastest`). The choice is cached per CPU, torch version, threads,
precision, input shape and architecture in ``$SEMLOC_HOME/inference_plans.json``
(:func:`semloc.io.home_dir`), so it is measured once per machine and model. On CUDA the
folded channels-last copy runs whole batches, as before (not calibrated).

Every candidate gives the plain network's numbers up to float rounding (folding moves
the last bits), so the choice never changes what a caller gets beyond that.
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import os
import time
from collections.abc import Mapping, Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import Tensor, nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from semloc.errors import SemlocInputError
from semloc.hardware import this_cpu
from semloc.io import home_dir, write_json_atomic

log = logging.getLogger(__name__)

CACHE_FILE = "inference_plans.json"
PLAN_VARIABLE = "SEMLOC_INFERENCE_PLAN"
"""``auto`` (the default: calibrated once per machine and model) or ``plain``."""
# a candidate must beat the plain network by this fraction of its time to be chosen:
# calibration timings on a busy machine move by a few percent
MARGIN = 0.05
# images per calibration pass: the first batch's, at least 32, at most 128, and fewer when
# a pass would take over CALIBRATION_PASS_S (at least 2): how many images go through at
# once decides which plan is fastest (on the AVX2 CPU, 16-image passes won on batches of
# 64 and tied with whole batches on batches of 32)
CALIBRATION_IMAGES = (32, 128)
CALIBRATION_PASS_S = 1.0
CALIBRATION_ROUNDS = 2  # timed passes of every candidate, interleaved; the best counts
# images of 120x160 per pass: 16 ran oneDNN's depthwise and 1x1 convolutions fastest on
# the AMX CPU, 4 the folded network on the AVX2 one (benchmarks/results/extract.json)
PASS_PIXELS = (16 * 120 * 160, 4 * 120 * 160)


@dataclass(frozen=True)
class InferencePlan:
    """How a network runs its forward passes: the same numbers up to float rounding."""

    channels_last: bool = False
    fold_batch_norm: bool = False
    pixels_per_pass: int | None = None  # None: the whole batch in one pass

    @property
    def name(self) -> str:
        """e.g. ``plain``, ``channels-last + folded BatchNorm, 307200 px per pass``."""
        parts = ["channels-last"] if self.channels_last else []
        parts += ["folded BatchNorm"] if self.fold_batch_norm else []
        name = " + ".join(parts) or "plain"
        return f"{name}, {self.pixels_per_pass} px per pass" if self.pixels_per_pass else name

    def network(self, module: nn.Module) -> nn.Module:
        """A frozen, eval-mode copy of ``module`` laid out for this plan (``module`` itself
        is untouched, so a network being trained never sees it)."""
        network = copy.deepcopy(module).eval()
        network.requires_grad_(False)
        if self.fold_batch_norm:
            fold_batch_norms(network)
        layout = torch.channels_last if self.channels_last else torch.contiguous_format
        return network.to(memory_format=layout)  # whatever layout ``module`` was trained in

    def passes(self, images: Tensor) -> list[Tensor]:
        """``images`` cut into this plan's forward passes, in this plan's layout."""
        if images.ndim != 4:
            return [images]
        if self.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        if self.pixels_per_pass is None:
            return [images]
        per_pass = max(1, self.pixels_per_pass // (images.shape[-2] * images.shape[-1]))
        return list(images.split(per_pass))


PLAIN = InferencePlan()
CUDA_PLAN = InferencePlan(channels_last=True, fold_batch_norm=True)
CPU_CANDIDATES: tuple[InferencePlan, ...] = (
    PLAIN,
    InferencePlan(fold_batch_norm=True),
    InferencePlan(channels_last=True, fold_batch_norm=True),
    *(InferencePlan(fold_batch_norm=True, pixels_per_pass=pixels) for pixels in PASS_PIXELS),
    *(InferencePlan(True, True, pixels) for pixels in PASS_PIXELS),
)
"""What the CPU calibration chooses from. Channels-last without folding is left out: it
was slower than plain on the AVX2 CPU and than channels-last with folding on the AMX one."""
_PLANS: dict[tuple[Path, str], InferencePlan] = {}  # (cache file, key) -> plan, this process


def fold_batch_norms(module: nn.Module) -> nn.Module:
    """``module`` (in eval mode) with every BatchNorm that directly follows a convolution
    inside an ``nn.Sequential`` folded into that convolution (in place; the BatchNorm
    becomes an identity): the same numbers up to float rounding."""
    for parent in module.modules():
        if not isinstance(parent, nn.Sequential):
            continue
        names = list(parent._modules)
        for conv_name, norm_name in zip(names, names[1:], strict=False):
            conv, norm = parent._modules[conv_name], parent._modules[norm_name]
            if isinstance(conv, nn.Conv2d) and isinstance(norm, nn.BatchNorm2d):
                parent._modules[conv_name] = fuse_conv_bn_eval(conv, norm)
                parent._modules[norm_name] = nn.Identity()
    return module


def fastest(seconds: Mapping[InferencePlan, float], margin: float = MARGIN) -> InferencePlan:
    """The plan of least ``seconds`` (for the same work); :data:`PLAIN` unless that one
    takes at most ``1 - margin`` of plain's time, so the choice is never slower than the
    plain network by more than the measurement's noise. Plain must have been timed."""
    if PLAIN not in seconds:
        raise ValueError("the plain network must be among the timed plans")
    best = min(seconds, key=seconds.__getitem__)
    return best if seconds[best] <= (1 - margin) * seconds[PLAIN] else PLAIN


def precision_context(device_type: str, precision: str) -> AbstractContextManager:
    """bf16 autocast on ``device_type`` for ``precision="bf16"``, else nothing."""
    if precision == "bf16":
        return torch.autocast(device_type, dtype=torch.bfloat16)
    return nullcontext()


def calibrate(
    module: nn.Module,
    sample: Tensor,
    precision: str = "fp32",
    candidates: Sequence[InferencePlan] = CPU_CANDIDATES,
) -> dict[InferencePlan, float]:
    """Seconds of one CPU pass over a calibration batch (``sample``'s images, repeated to
    :data:`CALIBRATION_IMAGES`) for each candidate, best of :data:`CALIBRATION_ROUNDS`
    rounds that interleave the candidates, after a warm-up pass of each (oneDNN builds
    its kernels on the first)."""
    networks = {plan: plan.network(module) for plan in candidates}

    def timed(plan: InferencePlan, images: Tensor) -> float:
        start = time.perf_counter()
        for chunk in plan.passes(images):
            networks[plan](chunk)
        return time.perf_counter() - start

    best = dict.fromkeys(candidates, float("inf"))
    with torch.no_grad(), precision_context("cpu", precision):
        timed(PLAIN, sample[:1])  # warm-up
        one = timed(PLAIN, sample[:1])
        least, most = CALIBRATION_IMAGES
        count = min(max(len(sample), least), most, int(CALIBRATION_PASS_S / max(one, 1e-6)))
        count = max(2, count)
        images = sample[torch.arange(count) % len(sample)]
        for plan in candidates:
            timed(plan, images)  # warm-up
        for _ in range(CALIBRATION_ROUNDS):
            for plan in candidates:
                best[plan] = min(best[plan], timed(plan, images))
    return best


def architecture_hash(module: nn.Module) -> str:
    """sha256 (16 hex digits) of what sets a network's speed and not its weights: its
    modules' description and its tensors' names and shapes."""
    text = repr(module) + "".join(
        f"{name}{tuple(t.shape)}"
        for name, t in (*module.named_parameters(), *module.named_buffers())
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def plan_key(module: nn.Module, sample: Tensor, precision: str) -> str:
    """The cache key of a choice: CPU, torch version and threads, precision, input shape,
    architecture."""
    shape = "x".join(map(str, sample.shape[1:]))
    threads = torch.get_num_threads()
    return (
        f"{this_cpu().key}|torch {torch.__version__}|{threads} threads|{precision}|{shape}|"
        f"{architecture_hash(module)}"
    )


def cache_path() -> Path:
    """Where the choices of this machine are kept: ``$SEMLOC_HOME/inference_plans.json``."""
    return home_dir() / CACHE_FILE


def plan_of(entry: Mapping) -> InferencePlan:
    """The plan of a cache entry (``{"plan": {field: value}}``); ``ValueError`` unless every
    field is there with its type."""
    fields = entry["plan"]
    plan = InferencePlan(**fields)
    pixels = plan.pixels_per_pass
    if not (
        isinstance(plan.channels_last, bool)
        and isinstance(plan.fold_batch_norm, bool)
        and (pixels is None or (type(pixels) is int and pixels > 0))
    ):
        raise ValueError(f"not a plan: {fields}")
    return plan


def read_cache(path: Path) -> dict[str, dict]:
    """The cached choices ``{key: entry}``; an unreadable or malformed file is ignored
    with a warning (the choices are measured again and the file rewritten)."""
    if not path.is_file():
        return {}
    try:
        plans = dict(json.loads(path.read_text(encoding="utf-8"))["plans"])
        for entry in plans.values():
            plan_of(entry)
        return plans
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, AttributeError) as exc:
        log.warning("%s: unreadable inference-plan cache (%s); measuring again", path, exc)
        return {}


def chosen_plan(module: nn.Module, sample: Tensor, precision: str) -> InferencePlan:
    """The plan ``module`` runs inputs shaped like ``sample`` with on the CPU: cached, or
    calibrated now (a few seconds at most) and cached; plain for an empty ``sample``, and
    always when ``$SEMLOC_INFERENCE_PLAN`` is ``plain`` (no calibration: a one-shot command
    on a machine it will not run on again, or a test suite; :data:`PLAN_VARIABLE`)."""
    setting = os.environ.get(PLAN_VARIABLE, "auto")
    if setting not in ("auto", "plain"):
        raise SemlocInputError(f"${PLAN_VARIABLE}: auto or plain, got {setting!r}")
    if not len(sample) or setting == "plain":
        return PLAIN
    path, key = cache_path(), plan_key(module, sample, precision)
    if (path, key) in _PLANS:
        return _PLANS[path, key]
    cached = read_cache(path)
    if key in cached:
        plan = plan_of(cached[key])
    else:
        seconds = calibrate(module, sample, precision)
        plan = fastest(seconds)
        cached[key] = {
            "plan": asdict(plan),
            "name": plan.name,
            "seconds": {p.name: round(s, 5) for p, s in seconds.items()},
        }
        try:
            write_json_atomic(path, {"plans": cached})
        except (OSError, SemlocInputError) as exc:  # a read-only or full home
            log.warning("%s: inference-plan cache not written (%s); measured again", path, exc)
    _PLANS[path, key] = plan
    return plan
