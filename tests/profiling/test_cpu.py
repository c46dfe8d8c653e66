"""The CPU description of profiling/cpu.py, from /proc/cpuinfo texts of the CPU classes the project runs on."""
from __future__ import annotations

import platform

import pytest

from profiling.cpu import BASELINE, cpu_description, parse_cpuinfo


def _cpuinfo(model: str | None, flags: str, key: str = "flags", processors: int = 2) -> str:
    block = ([f"model name\t: {model}"] if model else []) + [f"{key}\t\t: {flags}", "bogomips\t: 4800.00"]
    return "\n\n".join("\n".join([f"processor\t: {i}", *block]) for i in range(processors)) + "\n"


ZEN5 = "fpu sse sse2 avx avx2 fma avx512f avx512dq avx512_bf16 avx512_vnni avx512_vbmi2 avx512fp16"
SAPPHIRE = "sse2 avx avx2 avx512f avx512_vnni avx_vnni amx_bf16 amx_tile amx_int8"
ZEN3 = "fpu sse sse2 avx avx2 fma"
ALDER = "sse2 avx avx2 fma avx_vnni"


@pytest.mark.parametrize("model, flags, isa, isa_class", [
    ("AMD EPYC 9B45 128-Core Processor", ZEN5, ("avx2", "avx512f", "avx512_vnni"), "AVX-512 VNNI"),
    ("Intel(R) Xeon(R) Platinum 8481C", SAPPHIRE, ("avx2", "avx512f", "avx512_vnni", "avx_vnni", "amx_int8",
                                                   "amx_bf16"), "AMX"),
    ("AMD EPYC 7B13 64-Core Processor", ZEN3, ("avx2",), "AVX2"),
    ("12th Gen Intel(R) Core(TM) i7-12700", ALDER, ("avx2", "avx_vnni"), "AVX-VNNI"),
    ("QEMU Virtual CPU", "fpu sse sse2", (), BASELINE),
])
def test_model_flags_and_isa_class(model, flags, isa, isa_class):
    d = parse_cpuinfo(_cpuinfo(model, flags))
    assert (d.model, d.isa, d.isa_class) == (model, isa, isa_class)
    assert d.flags == frozenset(flags.split())


def test_flags_match_whole_words():
    """avx512fp16 is not avx512f, amx_int8_x is not amx_int8."""
    d = parse_cpuinfo(_cpuinfo("x", "avx2 avx512fp16 amx_int8_x"))
    assert d.isa == ("avx2",) and d.isa_class == "AVX2"


def test_arm_and_an_unreadable_cpuinfo(tmp_path):
    arm = parse_cpuinfo(_cpuinfo(None, "fp asimd evtstrm aes sve", key="Features"))
    assert arm.flags == frozenset({"fp", "asimd", "evtstrm", "aes", "sve"}) and arm.isa_class == BASELINE
    assert arm.model == (platform.processor() or "unknown")
    none = cpu_description(tmp_path / "no_cpuinfo")
    assert none.flags == frozenset() and none.isa == () and none.model == (platform.processor() or "unknown")


def test_this_machine():
    d = cpu_description()
    assert d.model and d.isa_class in ("AMX", "AVX-512 VNNI", "AVX-512", "AVX-VNNI", "AVX2", BASELINE)
    if platform.system() == "Linux" and platform.machine() in ("x86_64", "AMD64"):
        assert d.flags and "sse2" in d.flags
