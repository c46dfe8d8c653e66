"""Per-stage latency of the verifier: FP32 ORT, INT8 ORT, torch eager and (where installed) OpenVINO FP32 / INT8 of the
same weights.

    python -m pytest perf/ --benchmark-json=OUT.json                      # quick: tiny + edge-small
    DRIVEVER_PERF_FULL=1 python -m pytest perf/ --benchmark-json=OUT.json  # tiny, edge, paper; N up to 256

Groups: `<profile>-<stage>[-N<n>]-<threads>T`. Graph stages carry a roofline line in extra_info: analytic MACs per
call, GMAC/s at the median and the fraction of the measured matmul peak of the same dtype (test_peak.py).
"""
import pytest

from conftest import BACKENDS, N_VALUES, PROFILES, THREADS, rounds_for

from profiling.roofline import graph_macs

GRAPHS = ("encoder", "confidence", "refinement")


def _run(benchmark, runner, peaks, profile, backend, threads, stage, n=None):
    st = runner(profile, backend, threads)
    fn = st.make(stage, n or 1)
    rounds, warmup = rounds_for(profile, stage)
    benchmark.group = f"{profile}-{stage}" + (f"-N{n}" if n else "") + f"-{threads}T"
    benchmark.extra_info.update({"profile": profile, "backend": backend, "threads": threads, "stage": stage, "n": n})
    out = benchmark.pedantic(fn, rounds=rounds, warmup_rounds=warmup, iterations=1)
    assert out is not None
    if stage in GRAPHS:
        macs = graph_macs(st.manifest.raw["model_config"], stage, n or 1)
        benchmark.extra_info["macs"] = macs
        stats = getattr(benchmark, "stats", None)
        if stats is not None and getattr(stats, "stats", None) is not None and stats.stats.median > 0:
            rate = macs / stats.stats.median / 1e9
            peak = peaks[("int8" if backend.endswith("int8") else "fp32", threads)]
            benchmark.extra_info.update({"gmacs_per_s": rate, "peak_gmacs_per_s": peak, "fraction_of_peak": rate / peak})
    return out


@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("profile", PROFILES)
def test_encoder(benchmark, runner, peaks, profile, backend, threads):
    _run(benchmark, runner, peaks, profile, backend, threads, "encoder")


@pytest.mark.parametrize("n", N_VALUES)
@pytest.mark.parametrize("stage", ["confidence", "refinement", "heads"])
@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("profile", PROFILES)
def test_heads(benchmark, runner, peaks, profile, backend, threads, stage, n):
    """confidence / refinement graphs alone, and `heads` = both with reused scene tokens (encoder skipped)."""
    _run(benchmark, runner, peaks, profile, backend, threads, stage, n)


@pytest.mark.parametrize("n", N_VALUES)
@pytest.mark.parametrize("gate", ["e2e_closed", "e2e_open"])
@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("profile", PROFILES)
def test_end_to_end(benchmark, runner, peaks, profile, backend, threads, gate, n):
    """From 4 JPEG paths (640x360) to refined trajectories: preprocessing + encoder + gate (+ refinement)."""
    _run(benchmark, runner, peaks, profile, backend, threads, gate, n)
