"""semloc.hardware: reading the CPU, its native bf16 and AMX, its key, the per-CPU results."""

import json

import pytest
import torch
from conftest import REPO, one_line_error

from semloc import hardware
from semloc.errors import SemlocInputError
from semloc.hardware import Cpu, cpu_record, parse_cpuinfo, require_native_bf16, slug, write_per_cpu

# the first two processors of a 2-core AMD EPYC VM (flags shortened), as the kernel writes them
EPYC = """processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC
flags\t\t: fpu sse sse2 avx f16c fma avx2 bmi2
bugs\t\t: sysret_ss_attrs

processor\t: 1
model name\t: Something Else
flags\t\t: fpu avx512_bf16 amx_tile
"""
SAPPHIRE_RAPIDS_FLAGS = "avx2 avx512f avx512_bf16 avx512_fp16 amx_bf16 amx_tile amx_int8"
ARM = "processor\t: 0\nBogoMIPS\t: 243.75\nFeatures\t: fp asimd bf16 sve\nCPU part\t: 0xd40\n"


def test_cpuinfo_gives_the_first_processors_model_name_and_flags():
    assert parse_cpuinfo(EPYC) == (
        "AMD EPYC",
        frozenset({"fpu", "sse", "sse2", "avx", "f16c", "fma", "avx2", "bmi2"}),
    )
    assert parse_cpuinfo(ARM) == ("", frozenset({"fp", "asimd", "bf16", "sve"}))
    assert parse_cpuinfo("") == ("", frozenset())


def test_native_bf16_means_amx_or_avx512_bf16():
    epyc = Cpu("AMD EPYC", "AVX2", parse_cpuinfo(EPYC)[1])
    assert not epyc.native_bf16 and not epyc.amx
    spr = Cpu("Intel(R) Xeon(R) Platinum 8480+", "AVX512", frozenset(SAPPHIRE_RAPIDS_FLAGS.split()))
    assert spr.native_bf16 and spr.amx
    cooper = Cpu("Intel(R) Xeon(R) Gold 6348H", "AVX512", frozenset({"avx512f", "avx512_bf16"}))
    assert cooper.native_bf16 and not cooper.amx
    assert epyc.key == "amd-epyc-avx2"
    assert spr.key == "intel-r-xeon-r-platinum-8480-avx512"
    assert slug("  ") == "unknown"
    assert epyc.describe() == "AMD EPYC (torch capability AVX2, no AMX, no native bf16)"


def test_bf16_is_refused_in_one_line_naming_the_cpu_where_it_is_emulated():
    epyc = Cpu("AMD EPYC", "AVX2", frozenset({"avx2"}))
    with pytest.raises(SemlocInputError) as caught:
        require_native_bf16("precision bf16", epyc)
    line = str(caught.value)
    assert "\n" not in line and line.startswith("precision bf16 refused: this CPU, AMD EPYC")
    assert "torch capability AVX2" in line and "slower than fp32" in line
    require_native_bf16("precision bf16", Cpu("X", "AVX512", frozenset({"amx_bf16"})))


def test_a_rerun_replaces_its_own_cpus_entry_and_keeps_the_others(tmp_path):
    path = tmp_path / "bench.json"
    other = {"cpu": {"key": "unrecorded-intel-amx"}, "images_per_s": 186.1}
    path.write_text(json.dumps({"benchmark": "extract", "cpus": {"unrecorded-intel-amx": other}}))
    key = write_per_cpu(path, "extract", {"images_per_s": 1.0})
    key = write_per_cpu(path, "extract", {"images_per_s": 2.0})
    saved = json.loads(path.read_text())
    assert saved["benchmark"] == "extract" and set(saved["cpus"]) == {"unrecorded-intel-amx", key}
    assert saved["cpus"]["unrecorded-intel-amx"] == other
    assert saved["cpus"][key]["images_per_s"] == 2.0
    record = saved["cpus"][key]["cpu"]
    assert record["key"] == key == cpu_record()["key"]
    assert record["matmul_fp32_gflops"] > 0 and isinstance(record["native_bf16"], bool)


@pytest.fixture
def avx2_cpu(monkeypatch) -> Cpu:
    """This process's CPU read as the AVX2 AMD EPYC of issue 31 (no AMX, no AVX512-BF16),
    whatever it runs on."""
    if torch.cuda.is_available():
        pytest.skip("bf16 runs on CUDA here, not on the CPU")
    epyc = Cpu("AMD EPYC", "AVX2", parse_cpuinfo(EPYC)[1])
    monkeypatch.setattr(hardware, "this_cpu", lambda: epyc)
    return epyc


def test_extract_refuses_bf16_in_one_line_before_any_output(
    avx2_cpu, pr_checkpoint, tmp_path, capsys
):
    out = tmp_path / "stores"  # refused before the data folder is even looked at
    argv = ["extract", "--ckpt", str(pr_checkpoint), "--data", str(tmp_path / "data")]
    one_line_error(
        capsys,
        [*argv, "--out", str(out), "--precision", "bf16"],
        "precision bf16 refused: this CPU, AMD EPYC (torch capability AVX2",
        "use fp32",
    )
    assert not out.exists()


def test_a_bf16_trainer_precision_is_refused_on_such_a_cpu(avx2_cpu, tmp_path, capsys):
    argv = ["fit", "--config", str(REPO / "configs" / "netvlad" / "synthtown_rgb.yaml")]
    argv += ["--trainer.precision=bf16-mixed", f"--trainer.default_root_dir={tmp_path}"]
    one_line_error(capsys, argv, "trainer.precision bf16-mixed refused", "AVX2")
