"""The machine's matrix-multiply peak: one ORT MatMul (FP32) / MatMulInteger (U8S8, the INT8 kernels) 1024^3.
extra_info["gmacs_per_s"] is the roofline reference of the graph benchmarks."""
import pytest

from conftest import THREADS


@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("dtype", ["fp32", "int8"])
def test_matmul_peak(benchmark, dtype, threads):
    import numpy as np
    import onnxruntime as ort

    from calibration.roofline import matmul_model

    m = k = n = 1024
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    sess = ort.InferenceSession(matmul_model(dtype, m, k, n), so, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    a = rng.standard_normal((m, k)).astype(np.float32) if dtype == "fp32" else rng.integers(0, 256, (m, k)).astype(np.uint8)
    benchmark.group = "matmul-peak"
    y = benchmark.pedantic(sess.run, args=(None, {"A": a}), rounds=30, warmup_rounds=3)
    assert y[0].shape == (m, n)
    benchmark.extra_info.update({"dtype": dtype, "threads": threads, "macs": m * k * n})
    stats = getattr(benchmark, "stats", None)
    if stats is not None and getattr(stats, "stats", None) is not None:
        benchmark.extra_info["gmacs_per_s"] = m * k * n / stats.stats.min / 1e9
