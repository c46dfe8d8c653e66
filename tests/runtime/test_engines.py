"""The Verifier's engines (runtime/engines.py): OpenVINO runs the same graphs and manifest as ONNX Runtime and keeps
every promise of a Verifier (the gate, per-candidate status, non-finite outputs, bad-input errors, thread safety,
flat memory); "auto" picks the faster one and says so. The OpenVINO tests skip where `openvino` is not installed
(`pip install ".[openvino]"`); the core install's behaviour without it is checked in test_isolation.py."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from runtime import Verifier
from runtime.engines import installed_engines
from runtime.verifier import NONFINITE_CONFIDENCE, NONFINITE_REFINEMENT, PASSED, REFINED
from test_runtime import STATUS, Spy, candidates, run_in_threads

openvino = pytest.importorskip("openvino", reason="openvino is not installed (pip install \".[openvino]\"): "
                                                  "the OpenVINO engine is not tested here")

FP32_ATOL = 1e-4  # OpenVINO with f32 math against ONNX Runtime (measured ~2e-6 on the edge encoder)


@pytest.fixture(scope="module")
def ort_v(tiny_dir):
    return Verifier(tiny_dir, threads=2)


@pytest.fixture(scope="module")
def ov(tiny_dir):
    return Verifier(tiny_dir, threads=2, engine="openvino")


def test_openvino_runs_the_same_graphs_as_onnxruntime(ort_v, ov, images):
    assert ov.engine == "openvino" and ov.engine_choice is None and "engine='openvino'" in repr(ov)
    tok = {k: v.encode(images) for k, v in (("ort", ort_v), ("ov", ov))}
    np.testing.assert_allclose(tok["ov"], tok["ort"], rtol=0, atol=FP32_ATOL)
    traj = candidates(7)
    for n in (1, 7):  # N = 1 runs OpenVINO's static one-candidate graph, N = 7 the dynamic one
        t = traj[:n]
        np.testing.assert_allclose(ov.confidence(tok["ort"], STATUS, 1, t), ort_v.confidence(tok["ort"], STATUS, 1, t),
                                   rtol=0, atol=FP32_ATOL)
        np.testing.assert_allclose(ov.direction(tok["ort"], STATUS, 1, t), ort_v.direction(tok["ort"], STATUS, 1, t),
                                   rtol=0, atol=FP32_ATOL)
    a = ort_v.refine(images, STATUS, 1, traj, threshold=0.0)
    b = ov.refine(images, STATUS, 1, traj, threshold=0.0)
    assert a.status == b.status == (REFINED,) * 7
    np.testing.assert_allclose(b.trajectory, a.trajectory, rtol=0, atol=FP32_ATOL)
    assert set(b.timings) == set(a.timings) and b.timings["encoder"] > 0 and b.timings["refinement"] > 0


def test_the_gate_and_the_statuses_hold_on_openvino(tiny_dir, ov, images):
    traj = candidates(5)
    tok = ov.encode(images)
    closed = ov.refine(None, STATUS, 1, traj, scene_tokens=tok, threshold=1.0)
    assert closed.status == (PASSED,) * 5 and not closed.refined.any() and closed.timings["refinement"] == 0
    np.testing.assert_array_equal(closed.trajectory, traj)
    p = ov.confidence(tok, STATUS, 1, traj)
    th = float(np.median(p))
    r = ov.refine(None, STATUS, 1, traj, scene_tokens=tok, threshold=th)
    np.testing.assert_array_equal(r.refined, p > th)  # refined exactly where p > p_th

    def nan_rows(rows):
        def f(out, feeds):
            out = out.copy()
            out[rows] = np.nan
            return out
        return f

    w = Verifier(tiny_dir, threads=1, engine="openvino", threshold=0.0)
    w._sessions["confidence"] = Spy(w._sessions["confidence"], nan_rows([1]))
    w._sessions["refinement"] = Spy(w._sessions["refinement"], nan_rows([2]))
    r = w.refine(None, STATUS, 1, traj[:4], scene_tokens=tok)  # the refinement runs candidates 0, 2, 3
    assert r.status == (REFINED, NONFINITE_CONFIDENCE, REFINED, NONFINITE_REFINEMENT)
    np.testing.assert_array_equal(r.trajectory[[1, 3]], traj[[1, 3]])
    assert np.all(np.isfinite(r.trajectory)) and r.confidence[1] == 0.0 and r.failed.tolist() == [0, 1, 0, 1]


@pytest.mark.parametrize("call, match", [
    (lambda v: v.refine(None, STATUS, 1, np.zeros((4, 3), np.float32), scene_tokens=np.zeros((1, 1))),
     "trajectory has shape"),
    (lambda v: v.refine(None, STATUS, 7, candidates(2), scene_tokens=np.zeros((1, 1))), "command 7 is out of range"),
    (lambda v: v.encode({"CAM_F0": np.zeros((90, 160, 3), np.uint8)}), "missing cameras"),
    (lambda v: v.confidence(np.full((4, 4), np.nan, np.float32), STATUS, 1, candidates(1)), "non-finite"),
])
def test_bad_input_errors_are_the_same_on_openvino(ov, call, match):
    with pytest.raises(ValueError, match=match):
        call(ov)


def test_openvino_is_thread_safe(ov, images):
    """Concurrent refines on one Verifier: each thread gets the serial result; each graph keeps at most one infer
    request per concurrent caller."""
    tok = ov.encode(images)
    trajs = [candidates(1 + i % 3, seed=i) for i in range(8)]
    want = [ov.refine(None, STATUS, 1, t, scene_tokens=tok, threshold=0.0).trajectory for t in trajs]
    got = {}

    def work(i):
        for _ in range(5):
            got[i] = ov.refine(None, STATUS, 1, trajs[i], scene_tokens=tok, threshold=0.0).trajectory

    run_in_threads(work, 8)
    for i in range(8):
        np.testing.assert_array_equal(got[i], want[i])
    assert all(g.requests <= 8 for g in ov._sessions.values())


def test_openvino_memory_is_flat_over_calls(tiny_dir, images):
    """Sequential calls reuse one infer request per compiled graph (its buffers): none is made per call."""
    w = Verifier(tiny_dir, threads=1, engine="openvino", threshold=0.0)
    for i in range(50):
        w.refine(images, STATUS, 1, candidates(1 + i % 2, seed=i))
    assert {g: s.requests for g, s in w._sessions.items()} == {"encoder": 1, "confidence": 2, "refinement": 2}


def test_int8_graphs_run_on_openvino(tiny_dir, tmp_path, images):
    """A precision listed in the manifest runs on either engine; OpenVINO's bf16 float math is an option of its own."""
    from runtime.manifest import add_precision_variant

    d = tmp_path / "onnx"
    shutil.copytree(tiny_dir, d)
    add_precision_variant(d, "alt", {g: f"{g}.onnx" for g in ("encoder", "confidence", "refinement")})
    a = Verifier(d, precision="alt", engine="openvino").encode(images)
    b = Verifier(d, precision="alt", engine="openvino", inference_precision="bf16")
    assert b.inference_precision == "bf16"
    tok = b.encode(images)
    assert np.all(np.isfinite(tok)) and tok.shape == a.shape
    cos = float(np.sum(a * tok) / (np.linalg.norm(a) * np.linalg.norm(tok)))
    assert cos > 0.99  # bfloat16 keeps ~3 significant digits


def test_auto_measures_both_and_keeps_the_faster(tiny_dir):
    v = Verifier(tiny_dir, threads=1, engine="auto")
    c = v.engine_choice
    assert set(c["ms"]) == set(installed_engines()) == {"onnxruntime", "openvino"} and c["rounds"] >= 3
    assert v.engine == c["chosen"] == min(c["ms"], key=c["ms"].get) and v.engine in c["reason"]
    assert all(f"{e} {ms:.1f} ms" in c["reason"] for e, ms in c["ms"].items())


def test_auto_with_bf16_math_takes_openvino(tiny_dir):
    v = Verifier(tiny_dir, threads=1, engine="auto", inference_precision="bf16")
    assert v.engine == "openvino" and v.engine_choice["reason"] == "the only engine with bf16 float math"


def test_a_graph_that_differs_from_the_manifest_is_refused(tiny_dir, tmp_path):
    d = tmp_path / "onnx"
    shutil.copytree(tiny_dir, d)
    shutil.copyfile(d / "confidence.onnx", d / "swap.onnx")
    shutil.copyfile(d / "encoder.onnx", d / "confidence.onnx")  # the encoder's signature under the head's name
    m = json.loads((d / "manifest.json").read_text())
    from runtime.manifest import sha256_file

    m["graphs"]["fp32"]["confidence"]["sha256"] = sha256_file(d / "confidence.onnx")
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ValueError, match=r"graph signature .*\(OpenVINO\) differs from the manifest"):
        Verifier(d, engine="openvino")


@pytest.mark.parametrize("kw, match", [
    ({"engine": "tensorrt"}, r"engine 'tensorrt' is not one of"),
    ({"inference_precision": "bf16"}, "needs engine 'openvino'"),
    ({"engine": "openvino", "inference_precision": "fp8"}, "inference_precision 'fp8' is not one of"),
    ({"engine": "openvino", "providers": ["CPUExecutionProvider"]}, "providers .* are ONNX Runtime's"),
])
def test_bad_engine_options(tiny_dir, kw, match):
    with pytest.raises(ValueError, match=match):
        Verifier(tiny_dir, **kw)


def test_concurrent_heads_are_refused_on_openvino(tiny_dir):
    """OpenVINO ran two head graphs at once no faster than one after the other: the option is ONNX Runtime's."""
    for engine in ("openvino", "auto"):
        with pytest.raises(ValueError, match=f"concurrent_heads needs engine 'onnxruntime', got '{engine}'"):
            Verifier(tiny_dir, engine=engine, concurrent_heads=True)
