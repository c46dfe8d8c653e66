import json

import numpy as np
import onnx

from calibration.accuracy import MIN_DIRECTION_COSINE, MIN_GATE_AGREEMENT
from stages.calibrate import CalibrateOptions, run


def test_encoder_reader_yields_what_the_encoder_expects(tiny_fp32, world):
    import onnxruntime as ort

    from calibration.data import load_samples
    from calibration.reader import EncoderReader
    from runtime import Verifier
    from runtime.manifest import read_manifest
    from runtime.preprocess import Preprocessing

    m = read_manifest(tiny_fp32)
    samples = load_samples(world, "mini", m.camera_order)[:2]
    r = EncoderReader(samples, Preprocessing.from_manifest(m))
    sess = ort.InferenceSession(str(m.graph_path("fp32", "encoder")), providers=["CPUExecutionProvider"])
    (inp,) = sess.get_inputs()
    feeds = list(iter(r.get_next, None))
    assert len(feeds) == 2 and r.get_next() is None
    v = Verifier(tiny_fp32, threads=1)
    for f, s in zip(feeds, samples):
        assert list(f) == [inp.name]
        x = f[inp.name]
        assert x.dtype == np.float32 and x.flags.c_contiguous
        assert x.shape == (1, len(m.camera_order), 3, *m.image_size)
        np.testing.assert_array_equal(x[0], v.preprocess(s.images))  # the runtime's own preprocessing
        assert sess.run(None, f)[0].shape == (1, m.n_scene_tokens, m.token_dim)
    r.rewind()
    assert r.get_next() is not None


def test_heads_reader_fixed_candidate_count(tiny_fp32, world):
    import onnxruntime as ort

    from calibration.data import load_samples
    from calibration.reader import HeadsReader
    from runtime.manifest import read_manifest

    m = read_manifest(tiny_fp32)
    samples = load_samples(world, "mini", m.camera_order)[:2]
    tokens = [np.zeros((m.n_scene_tokens, m.token_dim), np.float32)] * 2
    r = HeadsReader(samples, tokens, n_candidates=5)
    sess = ort.InferenceSession(str(m.graph_path("fp32", "confidence")), providers=["CPUExecutionProvider"])
    names = [i.name for i in sess.get_inputs()]
    for f in iter(r.get_next, None):
        assert sorted(f) == sorted(names)
        assert f["trajectory"].shape == (5, 8, 3) and f["command"].sum() == 1
        assert sess.run(None, f)[0].shape == (5,)
    np.testing.assert_array_equal(r.feeds[0]["trajectory"][:len(samples[0].candidates)], samples[0].candidates)


def test_exclusions_found_in_preprocessed_graph(tiny_fp32, tmp_path):
    from calibration.quantize import attention_matmuls, output_layers, preprocess
    from models.config import tiny

    pre = onnx.load(str(preprocess(tiny_fp32 / "encoder.onnx", tmp_path / "pre.onnx")))
    assert len(attention_matmuls(pre)) == 2 * tiny().vit_depth  # Q K^T and P V per block
    (last,) = output_layers(pre)  # the neck
    node = next(n for n in pre.graph.node if n.name == last)
    assert node.op_type in ("MatMul", "Gemm")


def test_calibrate_tiny_int8_loads_and_agrees(calibrated, world):
    from runtime import Verifier

    out, report = calibrated
    assert report["accepted"], report["tried"]
    man = json.loads((out / "manifest.json").read_text())
    assert set(man["graphs"]) == {"fp32", "int8"}
    assert man["graphs"]["int8"]["encoder"]["file"] == "encoder.int8.onnx"
    assert (out / "encoder.int8.onnx").is_file()
    q = onnx.load(str(out / "encoder.int8.onnx"))
    assert any(n.op_type in ("QuantizeLinear", "DynamicQuantizeLinear") for n in q.graph.node)
    v8, v32 = Verifier(out, precision="int8", threads=1), Verifier(out, threads=1)
    from calibration.data import load_samples

    s = load_samples(world, "mini", v8.camera_order)[0]
    r8 = v8.refine(s.images, s.ego_status, s.command, s.candidates)
    r32 = v32.refine(s.images, s.ego_status, s.command, s.candidates)
    np.testing.assert_allclose(r8.confidence, r32.confidence, atol=0.05)
    # INT8 kernels differ between CPU classes (VNNI, AMX, AVX2), so only candidates whose FP32 confidence is
    # farther from the threshold than that tolerance must take the same gate decision.
    clear = np.abs(r32.confidence - v32.threshold) > 0.05
    assert clear.any()
    assert np.array_equal(r8.refined[clear], r32.refined[clear])
    x = report["accepted"]["metrics"]
    assert x["gate_agreement"] >= MIN_GATE_AGREEMENT and x["direction_cosine_mean"] >= MIN_DIRECTION_COSINE


def test_report_is_complete(calibrated):
    out, report = calibrated
    data = json.loads((out / "calibration_report.json").read_text())
    x = data["accepted"]["metrics"]
    for k in ("gate_agreement", "confidence_mae", "direction_cosine_mean", "refined_l2_mean_m",
              "refined_l2_gate_open_mean_m", "scene_token_cosine_mean"):
        assert np.isfinite(x[k]), k
    assert x["pdms_scenes"] >= 1
    for k in ("input", "fp32", "int8", "fp32_open", "int8_open"):
        assert 0.0 <= x["pdms"][k] <= 1.0, k
    md = (out / "calibration_report.md").read_text()
    for phrase in ("gate-decision agreement", "direction cosine", "confidence mean abs error", "refined-trajectory L2",
                   "PDMS", "Configurations tried"):
        assert phrase in md
    assert data["evaluation_scenes"] >= 1 and data["calibration_scenes"] >= 1


def test_failing_config_reports_layers_and_falls_back(onnx_dir, world, monkeypatch):
    import calibration.calibrate as cal

    real = cal.compare_precisions
    calls = []

    def first_fails(*a, **k):
        r = real(*a, **k)
        calls.append(r)
        if len(calls) == 1:
            r = dict(r, direction_cosine_mean=0.5, accepted=False)
        return r

    monkeypatch.setattr(cal, "compare_precisions", first_fails)
    report = run(CalibrateOptions(onnx=onnx_dir, data=world, split="mini", samples=2, eval_samples=2, candidates=4,
                                  heads="fp32", log=lambda s: None))
    assert len(report["tried"]) == 2 and not report["tried"][0]["metrics"]["accepted"]
    assert report["accepted"]["configuration"] == report["tried"][1]["label"]
    dbg = report["layer_debug"]
    assert dbg["worst_activations"] and dbg["worst_weights"]
    assert "Layers that hurt" in (onnx_dir / "calibration_report.md").read_text()
    # FP32 heads: the int8 precision reuses the FP32 head graphs
    man = json.loads((onnx_dir / "manifest.json").read_text())
    assert man["graphs"]["int8"]["confidence"]["file"] == "confidence.onnx"


def test_layer_debugger_is_skipped_above_its_memory_limit(onnx_dir, world, monkeypatch):
    """The QDQ debugger holds every activation of both graphs; above DEBUG_MAX_BYTES it is skipped (reported, no
    suggested exclusions) and the ladder goes on to the next rung."""
    import calibration.calibrate as cal

    pre = cal.preprocess(onnx_dir / "encoder.onnx", onnx_dir.parent / "encoder.pre.onnx")
    need = cal.debug_activation_bytes(pre, 2)
    assert need == 2 * cal.debug_activation_bytes(pre, 1) > 4 * 4 * 96 * 2  # at least the scene tokens, 2 graphs
    assert need < cal.DEBUG_MAX_BYTES  # the tiny encoder is debugged (previous test)
    real = cal.compare_precisions
    calls = []

    def two_fail(*a, **k):
        calls.append(1)
        r = real(*a, **k)
        return dict(r, direction_cosine_mean=0.5, accepted=False) if len(calls) <= 2 else r

    monkeypatch.setattr(cal, "compare_precisions", two_fail)
    monkeypatch.setattr(cal, "DEBUG_MAX_BYTES", 0)
    report = run(CalibrateOptions(onnx=onnx_dir, data=world, split="mini", samples=2, eval_samples=2, candidates=4,
                                  heads="fp32", log=lambda s: None))
    dbg = report["layer_debug"]
    assert dbg["skipped"] == "activation memory" and dbg["estimated_bytes"] == need and not dbg["exclude_suggestion"]
    labels = [t["label"] for t in report["tried"]]
    assert len(labels) == 3 and labels[2].startswith("dynamic")  # static, per-channel, (no debugger rung), dynamic
    assert report["accepted"]["configuration"] == labels[2]
    assert "Layer debugger skipped (activation memory)" in (onnx_dir / "calibration_report.md").read_text()
