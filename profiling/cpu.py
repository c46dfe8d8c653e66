"""What CPU a timing ran on, read from /proc/cpuinfo once for every report: model name, flags, ISA class.

The ISA class names the best matrix-multiply path the flags offer the INT8 graphs (ONNX Runtime's MLAS picks its
kernels the same way): AMX (Sapphire Rapids and later), AVX-512 VNNI (Ice Lake, Zen 4 and later), AVX-512,
AVX-VNNI (AVX2 plus VNNI, Alder Lake), AVX2, or baseline.
"""
from __future__ import annotations

import platform
from dataclasses import dataclass
from pathlib import Path

CPUINFO = Path("/proc/cpuinfo")
# the flags a report lists, in this order: what decides the speed of the FP32 and INT8 matrix multiplies
ISA_FLAGS = ("avx2", "avx512f", "avx512_vnni", "avx_vnni", "amx_int8", "amx_bf16")
# (ISA class, the flag that makes it), best first
ISA_CLASSES = (("AMX", "amx_int8"), ("AVX-512 VNNI", "avx512_vnni"), ("AVX-512", "avx512f"),
               ("AVX-VNNI", "avx_vnni"), ("AVX2", "avx2"))
BASELINE = "baseline"


@dataclass(frozen=True)
class CpuDescription:
    model: str  # "AMD EPYC 9B45", or platform.processor() / "unknown" where /proc/cpuinfo names none
    flags: frozenset[str]  # the first processor's flags ("Features" on ARM)

    @property
    def isa(self) -> tuple[str, ...]:
        """The ISA_FLAGS this CPU has, in ISA_FLAGS order."""
        return tuple(f for f in ISA_FLAGS if f in self.flags)

    @property
    def isa_class(self) -> str:
        """The best class of ISA_CLASSES whose flag this CPU has, else BASELINE."""
        return next((name for name, flag in ISA_CLASSES if flag in self.flags), BASELINE)


def parse_cpuinfo(text: str) -> CpuDescription:
    """The description in the text of /proc/cpuinfo (the first processor's `model name` and `flags` lines)."""
    model, flags = None, None
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            continue
        key = key.strip()
        if key == "model name" and model is None:
            model = value.strip()
        elif key in ("flags", "Features") and flags is None:
            flags = frozenset(value.split())
    return CpuDescription(model or platform.processor() or "unknown", flags or frozenset())


def cpu_description(path: str | Path = CPUINFO) -> CpuDescription:
    """This machine's CPU (an unreadable /proc/cpuinfo, e.g. not on Linux, gives no flags)."""
    try:
        text = Path(path).read_text()
    except OSError:
        text = ""
    return parse_cpuinfo(text)
