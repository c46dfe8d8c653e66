"""What CPU a timing ran on, read from /proc/cpuinfo once for every report: model name, flags, ISA class.

The ISA class names the best matrix-multiply path the flags offer the INT8 graphs (ONNX Runtime's MLAS picks its
kernels the same way): AMX (Sapphire Rapids and later), AVX-512 VNNI (Ice Lake, Zen 4 and later), AVX-512,
AVX-VNNI (AVX2 plus VNNI, Alder Lake), AVX2, or baseline. The CPU class (`class_name`, e.g. "zen5-avx512-vnni")
adds the core generation where the vendor's family number names it (AMD: family 23 Zen/Zen 2, 25 Zen 3/Zen 4 by
AVX-512, 26 Zen 5) and names the per-class performance reports (docs/perf/<class>.md).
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
    vendor: str = ""  # vendor_id: "AuthenticAMD", "GenuineIntel", "" where none is given
    family: int | None = None  # "cpu family"

    @property
    def isa(self) -> tuple[str, ...]:
        """The ISA_FLAGS this CPU has, in ISA_FLAGS order."""
        return tuple(f for f in ISA_FLAGS if f in self.flags)

    @property
    def isa_class(self) -> str:
        """The best class of ISA_CLASSES whose flag this CPU has, else BASELINE."""
        return next((name for name, flag in ISA_CLASSES if flag in self.flags), BASELINE)

    @property
    def generation(self) -> str:
        """"zen5", "zen4", "zen3", "zen2" (AMD by family number and AVX-512), "intel", or "cpu" otherwise."""
        if self.vendor == "AuthenticAMD" and self.family is not None:
            if self.family == 26:
                return "zen5"
            if self.family == 25:
                return "zen4" if "avx512f" in self.flags else "zen3"
            if self.family == 23:
                return "zen2"
        return "intel" if self.vendor == "GenuineIntel" else "cpu"

    @property
    def class_name(self) -> str:
        """The CPU class as a file-name slug: generation and ISA class, e.g. "zen5-avx512-vnni", "intel-amx"."""
        return f"{self.generation}-{self.isa_class.lower().replace('-', '').replace(' ', '-')}"


def parse_cpuinfo(text: str) -> CpuDescription:
    """The description in the text of /proc/cpuinfo (the first processor's `model name` and `flags` lines)."""
    model, flags, vendor, family = None, None, None, None
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            continue
        key = key.strip()
        if key == "model name" and model is None:
            model = value.strip()
        elif key in ("flags", "Features") and flags is None:
            flags = frozenset(value.split())
        elif key == "vendor_id" and vendor is None:
            vendor = value.strip()
        elif key == "cpu family" and family is None and value.strip().isdigit():
            family = int(value.strip())
    return CpuDescription(model or platform.processor() or "unknown", flags or frozenset(), vendor or "", family)


def cpu_description(path: str | Path = CPUINFO) -> CpuDescription:
    """This machine's CPU (an unreadable /proc/cpuinfo, e.g. not on Linux, gives no flags)."""
    try:
        text = Path(path).read_text()
    except OSError:
        text = ""
    return parse_cpuinfo(text)
