"""Analytic multiply-accumulates per graph call (from the manifest's model config) and the machine's measured
FP32 / INT8 matrix-multiply peak (one large ONNX Runtime MatMul / MatMulInteger), for roofline lines."""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from runtime.contract import N_CAMERAS, N_COMMANDS, N_POSES, POSE_DIM, STATUS_DIM


def lora_in_graph(manifest_raw: dict[str, Any]) -> bool:
    """Whether the encoder graph still runs LoRA as separate MatMuls (exports before LoRA folding, or unfolded)."""
    return not (manifest_raw.get("export_transforms") or {}).get("lora_folded_into_qkv", False)


def encoder_macs(cfg: dict[str, Any], batch: int = 1, lora: bool = True) -> int:
    """MACs of encoder.onnx for `batch` scenes (4 cameras each): patch embedding, blocks, attention, neck.

    `lora=False`: LoRA folded into qkv at export (its rank-r MatMuls are not in the graph)."""
    h, w = cfg["image_size"]
    p, d, mlp = cfg["patch_size"], cfg["vit_dim"], cfg["vit_mlp_dim"]
    r = cfg["lora_rank"] if lora else 0
    patches = (h // p) * (w // p)
    t = cfg["scene_registers"] + 1 + cfg["vit_registers"] + patches
    embed = patches * 3 * p * p * d
    block = t * 3 * d * d + t * 4 * d * r + 2 * t * t * d + t * d * d + 2 * t * d * mlp
    neck = cfg["scene_registers"] * d * cfg["d_model"]
    return int(batch * N_CAMERAS * (embed + cfg["vit_depth"] * block + neck))


def head_macs(cfg: dict[str, Any], graph: str, n: int, scene_kv: bool = True) -> int:
    """MACs of confidence.onnx or refinement.onnx for n candidates (trajectory encoder + decoder + head).

    `scene_kv` False leaves out the projection of the scene tokens into the cross-attention K/V (made once per
    scene by scene_kv.onnx in a shared-K/V onnx_dir and reused while the scene is)."""
    d, hid, ffn, hh = cfg["d_model"], cfg["embed_hidden"], cfg["ffn_dim"], cfg["head_hidden"]
    s = N_CAMERAS * cfg["scene_registers"]
    tok = n * (1 + N_POSES)  # 9 tokens per candidate
    traj = n * N_POSES * (POSE_DIM * hid + hid * d) + n * (N_POSES * POSE_DIM * hid + hid * d) \
        + (STATUS_DIM + N_COMMANDS) * hid + hid * d
    kv = s * 2 * d * d if scene_kv else 0
    layer = tok * 4 * d * d + 2 * n * 9 * 9 * d + kv + tok * 2 * d * d + 2 * tok * s * d + 2 * tok * d * ffn
    head = n * (2 * d * hh + hh) if graph == "confidence" else n * N_POSES * (2 * d * hh + hh * POSE_DIM)
    return int(traj + cfg["n_layers"] * layer + head)


def graph_macs(cfg: dict[str, Any], graph: str, n: int = 1, lora: bool = True, scene_kv: bool = True) -> int:
    return encoder_macs(cfg, lora=lora) if graph == "encoder" else head_macs(cfg, graph, n, scene_kv)


def matmul_model(dtype: str, m: int, k: int, n: int):
    """Serialized ONNX model of one (m, k) x (k, n) MatMul ("fp32") or MatMulInteger ("int8"), random weights."""
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    if dtype == "fp32":
        b = numpy_helper.from_array(rng.standard_normal((k, n)).astype(np.float32), "B")
        node = helper.make_node("MatMul", ["A", "B"], ["Y"])
        a_type, y_type = TensorProto.FLOAT, TensorProto.FLOAT
        inits = [b]
    else:  # uint8 activations x int8 weights -> int32 (the U8S8 kernel the INT8 graphs use)
        b = numpy_helper.from_array(rng.integers(-127, 128, (k, n)).astype(np.int8), "B")
        azp = numpy_helper.from_array(np.array(128, np.uint8), "azp")
        bzp = numpy_helper.from_array(np.array(0, np.int8), "bzp")
        node = helper.make_node("MatMulInteger", ["A", "B", "azp", "bzp"], ["Y"])
        a_type, y_type = TensorProto.UINT8, TensorProto.INT32
        inits = [b, azp, bzp]
    g = helper.make_graph([node], "peak", [helper.make_tensor_value_info("A", a_type, [m, k])],
                          [helper.make_tensor_value_info("Y", y_type, [m, n])], inits)
    model = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model.SerializeToString()


def matmul_session(dtype: str, m: int, k: int, n: int, threads: int):
    """An ORT session of `matmul_model` on `threads` intra-op threads (spinning on: one big call after another)."""
    from runtime.session import inference_session, session_options

    return inference_session(matmul_model(dtype, m, k, n), session_options(threads, spinning=True))


def matmul_input(dtype: str, m: int, k: int, seed: int = 1) -> np.ndarray:
    """A random (m, k) input A of `matmul_model`: float32 ("fp32") or uint8 activations ("int8")."""
    rng = np.random.default_rng(seed)
    return rng.standard_normal((m, k)).astype(np.float32) if dtype == "fp32" else \
        rng.integers(0, 256, (m, k)).astype(np.uint8)


def matmul_peak(dtype: str = "fp32", threads: int = 2, size: tuple[int, int, int] = (1024, 1024, 1024),
                seconds: float = 1.0) -> dict[str, Any]:
    """Best sustained GMAC/s of one ORT MatMul (fp32) or MatMulInteger (int8, U8S8) of `size` (M, K, N)."""
    m, k, n = size
    sess = matmul_session(dtype, m, k, n, threads)
    a = matmul_input(dtype, m, k)
    for _ in range(3):
        sess.run(None, {"A": a})
    times = []
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end or len(times) < 5:
        t0 = time.perf_counter()
        sess.run(None, {"A": a})
        times.append(time.perf_counter() - t0)
    best, med = min(times), float(np.median(times))
    macs = m * k * n
    return {"dtype": dtype, "threads": threads, "size": list(size), "gmacs_per_s": macs / best / 1e9,
            "gmacs_per_s_median": macs / med / 1e9, "runs": len(times)}
