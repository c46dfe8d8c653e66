"""`drivever --reproducible`: the same trained bytes on every x86 CPU class (AVX2, AVX-512, AMX).

What makes a CPU training run differ between machines is which SIMD kernels the libraries pick and how reductions
are split among threads. The mode pins both before any library loads, by re-executing the command with:

- torch's own kernels at AVX2 (`ATEN_CPU_CAPABILITY`), oneDNN's JIT at AVX2 (`ONEDNN_MAX_CPU_ISA`), MKL's
  BLAS on its AVX2 branch with strict conditional numerical reproducibility (`MKL_CBWR=AVX2,STRICT`);
- numpy's dispatched AVX-512 loops off (`NPY_DISABLE_CPU_FEATURES`, the ones this CPU has) and OpenBLAS on its
  Haswell (AVX2) kernels (`OPENBLAS_CORETYPE`);
- thread counts that do not follow the machine: auto (0) means parallel.threads.REPRODUCIBLE_CORES everywhere.

Every x86 class the project runs on has AVX2, so each can take these paths. OpenCV's decode and resize are integer
arithmetic, identical with its AVX-512 paths on or off (tests/test_reproducible.py), so they are left alone.
"""
from __future__ import annotations

import os
import sys

from parallel.threads import REPRODUCIBLE_ENV

FLAG = "--reproducible"
PINS = {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_CBWR": "AVX2,STRICT",
        "OPENBLAS_CORETYPE": "Haswell"}


def _numpy_avx512_targets() -> str:
    """numpy's dispatch targets above AVX2 that this CPU has (disabling one it lacks is an error in numpy)."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__ as targets, __cpu_features__ as have
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_dispatch__ as targets, __cpu_features__ as have
    return " ".join(t for t in targets if ("AVX512" in t or t == "X86_V4") and have.get(t))


def pinned_environment(env: dict[str, str]) -> dict[str, str]:
    """`env` with every pin of the mode (and the mode's own marker) set."""
    out = dict(env, **PINS, **{REPRODUCIBLE_ENV: "1"})
    disabled = _numpy_avx512_targets()
    if disabled:
        out["NPY_DISABLE_CPU_FEATURES"] = disabled
    return out


def is_pinned(env: dict[str, str] = os.environ) -> bool:
    return env.get(REPRODUCIBLE_ENV) == "1" and all(env.get(k) == v for k, v in PINS.items())


def reexec_pinned(argv: list[str]) -> None:
    """Replace this process with `python -m drivever.cli ARGV` under the pinned environment (never returns)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, [sys.executable, "-m", "drivever.cli", FLAG, *argv], pinned_environment(dict(os.environ)))
