"""The machine's matrix-multiply peak: one ORT MatMul (FP32) / MatMulInteger (U8S8, the INT8 kernels) 1024^3.
extra_info["gmacs_per_s"] is the roofline reference of the graph benchmarks."""
import pytest

from conftest import THREADS


@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("dtype", ["fp32", "int8"])
def test_matmul_peak(benchmark, dtype, threads):
    from profiling.roofline import matmul_input, matmul_session

    m = k = n = 1024
    sess = matmul_session(dtype, m, k, n, threads)
    a = matmul_input(dtype, m, k)
    benchmark.group = "matmul-peak"
    y = benchmark.pedantic(sess.run, args=(None, {"A": a}), rounds=30, warmup_rounds=3)
    assert y[0].shape == (m, n)
    benchmark.extra_info.update({"dtype": dtype, "threads": threads, "macs": m * k * n})
    stats = getattr(benchmark, "stats", None)
    if stats is not None and getattr(stats, "stats", None) is not None:
        benchmark.extra_info["gmacs_per_s"] = m * k * n / stats.stats.min / 1e9
