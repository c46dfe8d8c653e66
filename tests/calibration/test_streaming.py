"""Memory-bounded static calibration (calibration/streaming.py): the same ranges as ORT's MinMax calibrator, a
percentile range from the streamed histogram, and buffered activations that do not grow with the sample count."""
from __future__ import annotations

import numpy as np
import onnx
import pytest

from calibration.data import SceneSample
from calibration.quantize import QUANT_OPS, QuantConfig, exclusions, preprocess, quantize_graph
from calibration.reader import EncoderReader
from calibration.streaming import StreamingStats, calibrated_tensors, stream_ranges
from profiling.synthetic_inputs import candidates, synthetic_jpegs

from _lively import lively_tiny


@pytest.fixture(scope="module")
def encoder(tmp_path_factory):
    """The tiny lively encoder graph, pre-processed for quantization, and a reader factory over synthetic JPEGs."""
    from export.onnx_export import export_graph, fold_lora
    from models.const import IMAGE_MEAN, IMAGE_STD
    from runtime.preprocess import Preprocessing

    root = tmp_path_factory.mktemp("stream")
    model = lively_tiny()
    export_graph(fold_lora(model), "encoder", root / "encoder.onnx")
    pre_path = preprocess(root / "encoder.onnx", root / "encoder.pre.onnx")
    cams = model.cfg.camera_order
    samples = []
    for i in range(6):
        imgs = synthetic_jpegs(root / f"j{i}", (320, 180), seed=i)
        samples.append(SceneSample(f"s{i}", "synthetic", {c: imgs[c] for c in cams},
                                   np.zeros(4, np.float32), 1, candidates(2, seed=i), None))
    pre = Preprocessing(model.cfg.image_size, cams, IMAGE_MEAN, IMAGE_STD)
    return root, pre_path, lambda n: EncoderReader(samples[:n], pre)


def _exclude(pre_path):
    excl = exclusions(onnx.load(str(pre_path)), QuantConfig())
    return sorted({n for v in excl.values() for n in v})


def test_minmax_equals_orts_calibrator(encoder, tmp_path):
    from onnxruntime.quantization.calibrate import MinMaxCalibrater

    root, pre_path, reader = encoder
    ours, info = stream_ranges(pre_path, reader(4), QUANT_OPS, _exclude(pre_path), "minmax")
    assert info["samples"] == 4 and info["passes"] == 1 and info["tensors"] == len(ours) > 0
    cal = MinMaxCalibrater(str(pre_path), list(QUANT_OPS), augmented_model_path=str(tmp_path / "aug.onnx"))
    cal.augment_graph()
    cal.create_inference_session()
    cal.collect_data(reader(4))
    ref = cal.compute_data().data
    for t, (lo, hi) in ours.items():
        r_lo, r_hi = (float(np.asarray(v).reshape(-1)[0]) for v in ref[t].range_value)
        assert lo == pytest.approx(r_lo, rel=1e-6, abs=1e-7) and hi == pytest.approx(r_hi, rel=1e-6, abs=1e-7), t


def test_buffered_activations_do_not_grow_with_the_sample_count(encoder):
    root, pre_path, reader = encoder
    excl = _exclude(pre_path)
    peaks = {n: stream_ranges(pre_path, reader(n), QUANT_OPS, excl, "minmax")[1]["peak_buffered_bytes"]
             for n in (2, 6)}
    pct = {n: stream_ranges(pre_path, reader(n), QUANT_OPS, excl, "percentile")[1] for n in (2, 6)}
    model = onnx.load(str(pre_path))
    # one sample's calibrated activations (4 cameras x tokens x width floats each), held once, whatever the count
    assert peaks[2] == peaks[6] > 4 * 4 * 96 and pct[2]["peak_buffered_bytes"] == pct[6]["peak_buffered_bytes"] == peaks[2]
    assert pct[6]["passes"] == 2 and pct[6]["samples"] == 6
    assert len(calibrated_tensors(model, set(QUANT_OPS), set(excl))) == pct[6]["tensors"]


def test_percentile_range_from_the_streamed_histogram():
    rng = np.random.default_rng(0)
    chunks = [rng.normal(0, 1, 50_000).astype(np.float32) for _ in range(4)]
    s = StreamingStats(["x"], "percentile", bins=4096)
    for c in chunks:
        s.update({"x": c})
    s.start_histograms()
    for c in chunks:
        s.update({"x": c})
    lo, hi = s.ranges(99.0)["x"]
    ref = np.percentile(np.abs(np.concatenate(chunks)), 99.0)
    width = max(abs(s.lo["x"]), abs(s.hi["x"])) / 4096
    assert lo == -hi and abs(hi - ref) <= width + 1e-6  # within one histogram bin of the exact percentile
    with pytest.raises(ValueError, match="not one of"):
        StreamingStats(["x"], "entropy")


def test_quantize_graph_uses_the_streamed_ranges(encoder, tmp_path):
    root, pre_path, reader = encoder
    a = quantize_graph(root / "encoder.onnx", tmp_path / "a.onnx", QuantConfig(), reader(3), pre_path=pre_path)
    b = quantize_graph(root / "encoder.onnx", tmp_path / "b.onnx", QuantConfig(streaming=False), reader(3),
                       pre_path=pre_path)
    assert a["streaming_calibration"]["samples"] == 3 and b["streaming_calibration"] is None
    assert a["matmul_gemm_quantized"] == b["matmul_gemm_quantized"] > 0
    scales = {}
    for k in ("a", "b"):
        g = onnx.load(str(tmp_path / f"{k}.onnx")).graph
        scales[k] = {i.name: onnx.numpy_helper.to_array(i) for i in g.initializer if i.name.endswith("_scale")}
    assert scales["a"].keys() == scales["b"].keys() and scales["a"]
    for name in scales["a"]:  # ORT's own calibration gives the same scales
        np.testing.assert_allclose(scales["a"][name], scales["b"][name], rtol=1e-5)


def test_calibration_sessions_free_their_activations(encoder, monkeypatch, tiny_fp32):
    """The large-graph sessions calibration keeps open (encoding, streaming, the accuracy report's two Verifiers)
    run without ORT's arena and memory pattern, so each call's activations are freed when it ends instead of every
    session keeping its own peak (~7.5 GB for the paper encoder)."""
    import runtime
    import runtime.session
    from calibration import accuracy
    from calibration.reader import encode_all
    from calibration.streaming import _session

    root, pre_path, reader = encoder
    opened = []
    real = runtime.session.inference_session

    def spy(*a, **kw):
        sess = real(*a, **kw)
        opened.append(sess.get_session_options())
        return sess

    monkeypatch.setattr(runtime.session, "inference_session", spy)
    assert len(encode_all(pre_path, reader(2), 1)) == 2
    _session(onnx.load(str(pre_path)), [], 1)
    assert len(opened) == 2
    assert all(so.enable_cpu_mem_arena is False and so.enable_mem_pattern is False for so in opened)
    made = []

    class Spy(runtime.Verifier):
        def __init__(self, *a, **kw):
            made.append(kw.get("memory_arena", True))
            super().__init__(*a, **kw)

    monkeypatch.setattr(runtime, "Verifier", Spy)
    samples = [SceneSample("s0", "synthetic", reader(1).samples[0].images, np.zeros(4, np.float32), 1,
                           candidates(2), None)]
    accuracy.compare_precisions(tiny_fp32, samples, precision="fp32", n_candidates=2, score=False)
    assert made == [False, False]
    v = runtime.Verifier(tiny_fp32, threads=1, memory_arena=False)
    assert all(s.get_session_options().enable_cpu_mem_arena is False for s in v._sessions.values())
