"""The CPU semloc runs on: what it is, what it can do natively, how fast it multiplies.

Speed-ups measured on one processor can be slowdowns on another (issue 31: the
channels-last, BatchNorm-folded inference copy tuned on an Intel CPU with AMX ran 43 %
slower than the plain network on a 2-core AVX2 AMD EPYC, and bf16 16x slower than
fp32). So the code that picks a fast path asks this module which CPU it is on, and
every benchmark records it (:func:`cpu_record`) and keys its figures by it
(:attr:`Cpu.key`), so that results of different CPUs stay side by side.

torch is imported on use only: ``semloc --help`` imports this module's callers' parsers
without torch.
"""

from __future__ import annotations

import functools
import os
import platform
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from semloc.errors import SemlocInputError

CPUINFO = Path("/proc/cpuinfo")
# /proc/cpuinfo flags of native bf16 arithmetic (AMX tiles, AVX512-BF16 dot products)
BF16_FLAGS = ("amx_bf16", "avx512_bf16")
AMX_FLAGS = ("amx_tile", "amx_bf16", "amx_int8")
# What torch's CPU ops do with bf16 on a CPU without either (issue 31, AMD EPYC, AVX2):
# MobileNetV2 + NetVLAD extraction at 7.2 images/s against 114.8 in fp32.
BF16_EMULATED_COST = "about 16x slower than fp32"


@dataclass(frozen=True)
class Cpu:
    """One CPU as semloc sees it.

    ``model_name`` is the kernel's ``model name`` (lscpu's "Model name"),
    ``capability`` torch's ``torch.backends.cpu.get_cpu_capability()`` (the widest
    vector ISA its kernels use: ``AVX2``, ``AVX512``, ...), ``flags`` the kernel's
    ``flags`` of the first processor.
    """

    model_name: str
    capability: str
    flags: frozenset[str]

    @property
    def native_bf16(self) -> bool:
        """Whether bf16 arithmetic runs in hardware (AMX or AVX512-BF16)."""
        return any(flag in self.flags for flag in BF16_FLAGS)

    @property
    def amx(self) -> bool:
        """Whether the CPU has Intel AMX tiles."""
        return any(flag in self.flags for flag in AMX_FLAGS)

    @property
    def key(self) -> str:
        """A stable name to key results by: the model name's slug and the capability,
        e.g. ``amd-epyc-avx2``."""
        return slug(f"{self.model_name} {self.capability}")

    def describe(self) -> str:
        """One phrase for messages: ``AMD EPYC (torch capability AVX2, no AMX, no native bf16)``."""
        amx = "AMX" if self.amx else "no AMX"
        bf16 = "native bf16" if self.native_bf16 else "no native bf16"
        return f"{self.model_name} (torch capability {self.capability}, {amx}, {bf16})"


def slug(text: str) -> str:
    """Lower-case letters and digits of ``text``, runs of anything else one ``-``."""
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "unknown"


def parse_cpuinfo(text: str) -> tuple[str, frozenset[str]]:
    """``(model name, flags)`` of the first processor in a ``/proc/cpuinfo`` text.

    x86 kernels write ``model name`` and ``flags``; ARM kernels ``Features`` and often no
    model name (then ``""``)."""
    fields: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if fields:
                break  # the first processor's block is enough
            continue
        name, sep, value = line.partition(":")
        if sep:
            fields.setdefault(name.strip().lower(), value.strip())
    flags = fields.get("flags") or fields.get("features") or ""
    return fields.get("model name", ""), frozenset(flags.split())


@functools.cache
def this_cpu() -> Cpu:
    """The CPU of this process (read once)."""
    import torch

    try:
        model, flags = parse_cpuinfo(CPUINFO.read_text(errors="replace"))
    except OSError:
        model, flags = "", frozenset()
    return Cpu(
        model_name=model or platform.processor() or platform.machine() or "unknown",
        capability=torch.backends.cpu.get_cpu_capability(),
        flags=flags,
    )


def matmul_gflops(seconds: float = 0.3, size: int = 1024) -> float:
    """fp32 GFLOP/s of ``size`` x ``size`` matrix products on torch's threads, measured
    for about ``seconds`` after one warm-up product: the peak a forward pass is held
    against."""
    import torch

    a = torch.rand(size, size, generator=torch.Generator().manual_seed(0))
    a @ a
    products, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        a @ a
        products += 1
    return 2 * size**3 * products / elapsed / 1e9


def cpu_record() -> dict[str, Any]:
    """What a benchmark JSON records of the machine its numbers come from, the measured
    matmul peak included (about 0.3 s)."""
    import torch

    cpu = this_cpu()
    return {
        "key": cpu.key,
        "model_name": cpu.model_name,
        "torch_cpu_capability": cpu.capability,
        "native_bf16": cpu.native_bf16,
        "amx": cpu.amx,
        "matmul_fp32_gflops": round(matmul_gflops(), 1),
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }


def require_native_bf16(what: str = "precision bf16", cpu: Cpu | None = None) -> None:
    """Refuse bf16 on a CPU without native bf16, in one line naming ``what`` was asked,
    the CPU and the cost: torch emulates bf16 there, far slower than fp32
    (:data:`BF16_EMULATED_COST`)."""
    cpu = cpu or this_cpu()
    if not cpu.native_bf16:
        raise SemlocInputError(
            f"{what} refused: this CPU, {cpu.describe()}, has no AMX or AVX512-BF16, "
            f"so bf16 runs emulated, {BF16_EMULATED_COST}; use fp32"
        )


def write_per_cpu(path: str | os.PathLike, benchmark: str, entry: dict[str, Any]) -> str:
    """Put a benchmark's ``entry`` for this CPU into the JSON at ``path``, beside the other
    CPUs' entries: ``{"benchmark": ..., "cpus": {cpu key: entry}}``. A rerun on this CPU
    replaces this CPU's entry only; the entry gets this CPU's :func:`cpu_record` as
    ``cpu`` unless it holds one. Returns the key."""
    from semloc.io import read_json_sidecar, write_json_atomic

    path = Path(path)
    cpus = (
        read_json_sidecar(path, f"{benchmark} results", ("cpus",))["cpus"] if path.is_file() else {}
    )
    entry = {"cpu": cpu_record(), **entry}
    key = str(entry["cpu"]["key"])
    write_json_atomic(path, {"benchmark": benchmark, "cpus": {**cpus, key: entry}})
    return key
