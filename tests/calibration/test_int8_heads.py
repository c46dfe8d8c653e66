"""The INT8 head kinds of calibration: blockwise heads (calibration/quantize.py mode "blockwise": 8-bit symmetric
weight blocks in MatMulNBits, the first/last layers kept in float, outputs close to FP32), when a kind pays, and the
ladder's rungs for them."""
from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
from onnx import numpy_helper

from calibration.quantize import BLOCKWISE_OP, QuantConfig


def _attr(node, name):
    return next(onnx.helper.get_attribute_value(a) for a in node.attribute if a.name == name)


def test_blockwise_weights_are_within_half_a_step_of_fp32(tiny_fp32, tmp_path):
    """Every MatMulNBits holds W (K x N) as 8-bit codes q with one scale s per block of 32 rows of a column:
    (q - 128) * s reconstructs W to within |s| / 2 (round to nearest) wherever q is not saturated (0 < q < 255)
    and within |s| everywhere, and |s| is at most max|W_block| / 127 (ORT signs s so that the block's largest
    weight maps to code 0; a weight of the other sign as large would need code 256 and saturates at 255)."""
    from calibration.calibrate import BLOCKWISE_HEADS
    from calibration.quantize import input_layers, output_layers, preprocess, quantize_graph

    pre = preprocess(tiny_fp32 / "refinement.onnx", tmp_path / "pre.onnx")
    info = quantize_graph(tiny_fp32 / "refinement.onnx", tmp_path / "q.onnx", BLOCKWISE_HEADS, pre_path=pre)
    fp = onnx.load(str(pre))
    weights = {i.name: numpy_helper.to_array(i) for i in fp.graph.initializer}
    by_name = {n.name: n for n in fp.graph.node}
    q = onnx.load(str(tmp_path / "q.onnx"))
    inits = {i.name: numpy_helper.to_array(i) for i in q.graph.initializer}
    nbits = [n for n in q.graph.node if n.op_type == BLOCKWISE_OP]
    assert nbits and info["matmul_gemm_quantized"] == len(nbits) == info["ops"][BLOCKWISE_OP]
    kept = set(input_layers(fp)) | set(output_layers(fp))
    assert kept and not kept & {n.name.removesuffix("_Q8") for n in nbits}  # first/last layers stay float
    checked = 0
    for n in nbits:
        assert (_attr(n, "bits"), _attr(n, "block_size"), _attr(n, "accuracy_level")) == (8, 32, 4)
        k, cols = _attr(n, "K"), _attr(n, "N")
        src = by_name.get(n.name.removesuffix("_Q8"))
        if src is None or src.input[1] not in weights:
            continue
        w = weights[src.input[1]]  # (K, N)
        codes = inits[n.input[1]].reshape(cols, -1)[:, :k].astype(np.float64)  # (N, K), blocks along K
        scales = inits[n.input[2]].reshape(cols, -1).astype(np.float64)  # (N, K / 32)
        step = np.repeat(scales, 32, axis=1)[:, :k]
        err = np.abs((codes - 128) * step - w.T)
        tol = 1e-6 * np.abs(w).max()
        inner = (codes > 0) & (codes < 255)
        assert inner.mean() > 0.9 and np.all(err[inner] <= np.abs(step[inner]) / 2 + tol), n.name
        assert np.all(err <= np.abs(step) + tol), n.name
        amax = np.abs(np.pad(w.T, ((0, 0), (0, (-k) % 32)))).reshape(cols, -1, 32).max(axis=2)
        assert np.all(np.abs(scales) <= amax / 127 * (1 + 1e-5) + 1e-12), n.name
        checked += 1
    assert checked == len(nbits)


@pytest.mark.parametrize("kind", ["dynamic", "blockwise"])
def test_uncalibrated_int8_heads_follow_fp32_through_the_verifier(kind, onnx_dir, world):
    """The two head kinds that need no calibration data, on the FP32 encoder: confidence within 0.02, direction
    cosine above 0.99 (the acceptance's) for every candidate."""
    from calibration.calibrate import INT8_FILES, head_config
    from calibration.data import load_samples
    from calibration.quantize import quantize_graph
    from runtime import Verifier
    from runtime.contract import HEAD_GRAPHS
    from runtime.manifest import add_precision_variant, read_manifest

    m = read_manifest(onnx_dir)
    files = {"encoder": m.graphs["fp32"]["encoder"].file}
    for g in HEAD_GRAPHS:
        quantize_graph(m.graph_path("fp32", g), onnx_dir / INT8_FILES[g], head_config(kind, QuantConfig()))
        files[g] = INT8_FILES[g]
    add_precision_variant(onnx_dir, "int8", files)
    v8, v32 = Verifier(onnx_dir, precision="int8", threads=1), Verifier(onnx_dir, threads=1)
    for s in load_samples(world, "mini", m.camera_order)[:3]:
        tok = v32.encode(v32.preprocess(s.images))
        p8, p32 = (v.confidence(tok, s.ego_status, s.command, s.candidates) for v in (v8, v32))
        np.testing.assert_allclose(p8, p32, atol=0.02)
        u8, u32 = (v.direction(tok, s.ego_status, s.command, s.candidates).reshape(len(s.candidates), -1)
                   for v in (v8, v32))
        cos = np.sum(u8 * u32, axis=1) / (np.linalg.norm(u8, axis=1) * np.linalg.norm(u32, axis=1))
        assert cos.min() > 0.99


def test_the_ladder_tries_the_int8_head_kinds_it_is_given_before_fp32_heads():
    from calibration.calibrate import BLOCKWISE_HEADS, DYNAMIC_HEADS, HEAD_KINDS, fallback_ladder

    base = QuantConfig(name="static-minmax")
    labels = [r.label for r in fallback_ladder(base, HEAD_KINDS)]
    assert labels[:4] == ["static-minmax, INT8 heads", "static-minmax, dynamic INT8 heads",
                          "static-minmax, blockwise INT8 heads", "static-minmax, FP32 heads"]
    rungs = fallback_ladder(base, ("blockwise", "static"))
    assert [r.heads for r in rungs[:3]] == [BLOCKWISE_HEADS, base, None] and rungs[0].encoder == base
    assert DYNAMIC_HEADS.mode == "dynamic" and DYNAMIC_HEADS.per_channel
    assert all(r.heads is None for r in fallback_ladder(base))


@pytest.mark.parametrize("fp32, int8, pays", [
    ([1.0, 10.0], [0.95, 8.0], True),  # faster on the batch, not slower for one
    ([1.0, 10.0], [0.8, 10.5], True),  # faster for one, within 10 % on the batch
    ([1.0, 10.0], [0.8, 11.5], False),  # more than 10 % slower on the batch
    ([1.0, 10.0], [1.2, 8.0], False),  # more than 10 % slower for one
    ([1.0, 10.0], [0.95, 9.5], False),  # faster, but by less than 10 % anywhere
])
def test_when_int8_heads_pay(fp32, int8, pays):
    from calibration.calibrate import int8_heads_pay

    assert int8_heads_pay(fp32, int8) is pays


def test_paying_kinds_fastest_first():
    from calibration.calibrate import paying_kinds

    t = {"confidence": {"fp32_ms": [1, 10], "static_ms": [0.7, 6], "dynamic_ms": [0.5, 6], "blockwise_ms": [0.8, 9],
                        "pays": {"static": True, "dynamic": True, "blockwise": True}},
         "refinement": {"fp32_ms": [1, 10], "static_ms": [0.7, 6], "dynamic_ms": [0.6, 6], "blockwise_ms": [0.8, 12],
                        "pays": {"static": True, "dynamic": True, "blockwise": False}}}
    assert paying_kinds(t) == ("dynamic", "static")  # blockwise fails for one head; dynamic faster at N = 1


def test_calibrate_falls_back_through_the_int8_head_kinds(onnx_dir, world, monkeypatch):
    """heads="int8" tries every kind: when the static and dynamic heads fail, the blockwise rung is accepted."""
    import calibration.calibrate as cal
    from runtime import Verifier
    from stages.calibrate import CalibrateOptions, run

    real = cal.compare_precisions
    calls = []

    def two_fail(*a, **k):
        r = real(*a, **k)
        calls.append(1)
        return dict(r, direction_cosine_mean=0.5, accepted=False) if len(calls) <= 2 else r

    monkeypatch.setattr(cal, "compare_precisions", two_fail)
    report = run(CalibrateOptions(onnx=onnx_dir, data=world, split="mini", samples=2, eval_samples=2, candidates=4,
                                  heads="int8", log=lambda s: None))
    assert [t["label"] for t in report["tried"]] == ["static-minmax, INT8 heads", "static-minmax, dynamic INT8 heads",
                                                     "static-minmax, blockwise INT8 heads"]
    assert [t["heads"]["mode"] for t in report["tried"]] == ["static", "dynamic", "blockwise"]
    assert report["accepted"]["configuration"] == "static-minmax, blockwise INT8 heads"
    man = json.loads((onnx_dir / "manifest.json").read_text())
    assert man["precision_notes"]["int8"]["heads"]["mode"] == "blockwise"
    for g in ("confidence", "refinement"):
        q = onnx.load(str(onnx_dir / man["graphs"]["int8"][g]["file"]))
        assert any(n.op_type == BLOCKWISE_OP for n in q.graph.node)
    r = Verifier(onnx_dir, precision="int8", threads=1).refine(
        None, np.zeros(4), 1, np.zeros((3, 8, 3), np.float32), scene_tokens=np.zeros((64, 128), np.float32))
    assert np.isfinite(r.trajectory).all()
    md = (onnx_dir / "calibration_report.md").read_text()
    assert "blockwise INT8 heads" in md
    for t in report["tried"]:  # each rung's row names every engine's gate agreement and direction cosine
        y = t["metrics"]["engines"]["onnxruntime"]
        assert f"onnxruntime {100 * y['gate_agreement']:.2f} % / {y['direction_cosine_mean']:.5f}" in md
    assert f"Written by `drivever calibrate --onnx {onnx_dir} " in md and "--heads int8" in md
    assert f"at code revision {report['code_revision']} on " in md and report["code_revision"]
