"""`calibrate` on a shared-K/V onnx_dir (export --shared-kv): INT8 heads are calibrated on the scene K/V they
read, the scene_kv graph stays FP32, and the int8 precision loads and matches the FP32 gate."""
from __future__ import annotations

import json

import numpy as np

from _lively import lively_tiny


def test_calibrate_a_shared_kv_dir(world, tmp_path):
    from export.onnx_export import export_onnx
    from models.checkpoint import save_checkpoint
    from runtime import Verifier
    from runtime.contract import SCENE_KV_GRAPH
    from stages.calibrate import CalibrateOptions, run

    save_checkpoint(tmp_path / "V.pt", lively_tiny())
    out = tmp_path / "onnx"
    export_onnx(tmp_path / "V.pt", out, "tiny", shared_kv=True, log=lambda s: None)
    report = run(CalibrateOptions(onnx=out, data=world, split="mini", samples=2, eval_samples=2, candidates=4,
                                  heads="int8", log=lambda s: None))
    first = report["tried"][0]
    assert first["heads"] != "fp32"  # INT8 heads were quantized, fed with the scene K/V
    q = {k: v for k, v in report["quantization"].items() if k.startswith("confidence/")}
    assert q and all(v["matmul_gemm_quantized"] > 0 for v in q.values())
    assert np.isfinite(first["metrics"]["gate_agreement"])
    if report["accepted"] is not None:
        man = json.loads((out / "manifest.json").read_text())
        assert man["graphs"]["int8"][SCENE_KV_GRAPH]["file"] == f"{SCENE_KV_GRAPH}.onnx"  # FP32 K/V graph reused
        v8 = Verifier(out, precision="int8", threads=1)
        assert v8.shared_scene_kv
        r = v8.refine(None, np.zeros(4), 1, np.zeros((3, 8, 3), np.float32),
                      scene_tokens=np.zeros((v8.manifest.n_scene_tokens, v8.manifest.token_dim), np.float32))
        assert np.isfinite(r.trajectory).all()


def test_timing_int8_of_a_shared_kv_dir(tmp_path):
    """profiling.edge_size.int8_for_timing (the profile's and perf/concurrent_heads.py's timing graphs) calibrates
    shared-K/V heads on the scene K/V they read and lists the FP32 scene_kv graph under int8."""
    import onnx

    from export.onnx_export import export_onnx
    from models.checkpoint import save_checkpoint
    from profiling.edge_size import int8_for_timing, synthetic_samples
    from runtime import Verifier
    from runtime.contract import SCENE_KV_GRAPH
    from runtime.manifest import read_manifest

    save_checkpoint(tmp_path / "V.pt", lively_tiny())
    out = tmp_path / "onnx"
    export_onnx(tmp_path / "V.pt", out, "tiny", shared_kv=True, log=lambda s: None)
    info = int8_for_timing(out, synthetic_samples(read_manifest(out).camera_order, 2, tmp_path / "jpegs"),
                           n_candidates=3)
    assert info["confidence"]["matmul_gemm_quantized"] > 0
    m = read_manifest(out)
    assert m.graphs["int8"][SCENE_KV_GRAPH].file == m.graphs["fp32"][SCENE_KV_GRAPH].file
    q = onnx.load(str(m.graph_path("int8", "refinement")))
    assert any(n.op_type == "QuantizeLinear" for n in q.graph.node)
    v8 = Verifier(out, precision="int8", threads=1)
    r = v8.refine(None, np.zeros(4), 1, np.zeros((2, 8, 3), np.float32),
                  scene_tokens=np.zeros((m.n_scene_tokens, m.token_dim), np.float32))
    assert np.isfinite(r.trajectory).all()
