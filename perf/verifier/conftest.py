"""Fixtures of the verifier benchmarks: onnx_dirs per profile, stage runners, the measured matmul peaks.

Quick setting (default; CI runs it with --benchmark-disable): profiles tiny + edge-small (the edge architecture
at 112x196), N in {1, 64}, 2 threads, torch eager on tiny only. DRIVEVER_PERF_FULL=1: profiles tiny, edge, paper; N in {1, 16, 64, 256};
threads 1 and 2. onnx_dirs are built once into pytest's cache dir (keyed by a hash of the model/export/
calibration/runtime code; DRIVEVER_PERF_CACHE overrides the place) or taken from DRIVEVER_PERF_ONNX_<PROFILE> (e.g. DRIVEVER_PERF_ONNX_EDGE=/path; the
dir may hold V.pt for the torch rows).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

import builders  # noqa: E402

from runtime.engines import installed_engines  # noqa: E402

FULL = os.environ.get("DRIVEVER_PERF_FULL") == "1"
PROFILES = ("tiny", "edge", "paper") if FULL else ("tiny", "edge-small")
N_VALUES = (1, 16, 64, 256) if FULL else (1, 64)
THREADS = (1, 2) if FULL else (2,)
# ONNX Runtime FP32 / INT8, torch eager, and OpenVINO's FP32 / INT8 where the optional extra is installed
BACKENDS = ("fp32", "int8", "torch") + (("openvino/fp32", "openvino/int8") if "openvino" in installed_engines() else ())


def rounds_for(profile: str, stage: str) -> tuple[int, int]:
    """(rounds, warmup) of a benchmark: the paper encoder takes seconds per call."""
    heavy = stage in ("encoder", "e2e_closed", "e2e_open")
    if profile == "paper" and heavy:
        return 3, 1
    if profile == "edge" and heavy:
        return 20, 3
    return (30, 5) if heavy else (100, 10)


@pytest.fixture(scope="session")
def onnx_dirs(request, tmp_path_factory):
    if os.environ.get("DRIVEVER_PERF_CACHE"):
        base = Path(os.environ["DRIVEVER_PERF_CACHE"])
    elif getattr(request.config, "cache", None) is not None:  # pytest's cache dir: kept between runs
        base = Path(request.config.cache.mkdir("drivever-perf"))
    else:
        base = tmp_path_factory.mktemp("drivever-perf")
    cache = base / builders.code_hash()
    out = {}

    def get(profile: str) -> Path:
        if profile not in out:
            env = os.environ.get(f"DRIVEVER_PERF_ONNX_{profile.upper().replace('-', '_')}")
            out[profile] = Path(env) if env else builders.build(profile, cache / profile)
        return out[profile]

    return get


_RUNNERS: dict = {}


@pytest.fixture(scope="session")
def runner(onnx_dirs):
    """runner(profile, backend, threads) -> a VerifierStages / TorchStages (built once per session)."""
    from profiling.stage_timers import VerifierStages, TorchStages
    from profiling.synthetic_inputs import synthetic_jpegs

    def get(profile: str, backend: str, threads: int):
        key = (profile, backend, threads)
        if key not in _RUNNERS:
            if backend == "torch" and not FULL and profile != "tiny":
                pytest.skip("quick setting: torch eager on the tiny profile only (DRIVEVER_PERF_FULL=1 for all)")
            d = onnx_dirs(profile)
            imgs = synthetic_jpegs(d / "jpegs" / "bench", (640, 360))
            if backend == "torch":
                if not (d / "V.pt").is_file():
                    pytest.skip(f"no V.pt in {d} for torch eager")
                _RUNNERS[key] = TorchStages(d / "V.pt", d, threads, imgs)
            else:
                from runtime.manifest import read_manifest

                engine, _, precision = backend.rpartition("/")
                if precision not in read_manifest(d).graphs:
                    pytest.skip(f"{d} lists no {precision} graphs")
                _RUNNERS[key] = VerifierStages(d, precision, threads, imgs, engine=engine or "onnxruntime")
        return _RUNNERS[key]

    return get


@pytest.fixture(scope="session")
def peaks():
    """Measured matmul peaks [GMAC/s] per (dtype, threads), for the roofline fields of the graph benchmarks."""
    from profiling.roofline import matmul_peak

    return {(d, t): matmul_peak(d, t, seconds=0.3)["gmacs_per_s"] for d in ("fp32", "int8") for t in THREADS}
