"""DriveVer's edge runtime: numpy + onnxruntime + opencv only; everything it needs is in the onnx_dir's manifest.

    from runtime import Verifier
    v = Verifier(onnx_dir)                      # precision, threads, threshold, alpha, providers are options
    v = Verifier(onnx_dir, engine="openvino")   # the same graphs on OpenVINO (pip install ".[openvino]"); or "auto"
    r = v.refine(images, ego_status, command, trajectory)
    tokens = v.encode(images); r = v.refine(None, ego_status, command, trajectory, scene_tokens=tokens)

The public names are imported on first use, so `runtime.contract` and `runtime.manifest` load without
onnxruntime or OpenCV (the training side imports them).
"""
from __future__ import annotations

__all__ = ["Preprocessing", "RefineResult", "UntrainedModelWarning", "VerifiedAgent", "Verifier", "read_rgb"]


def __getattr__(name: str):
    if name in ("Preprocessing", "read_rgb"):
        from runtime import preprocess
        return getattr(preprocess, name)
    if name in ("RefineResult", "UntrainedModelWarning", "Verifier"):
        from runtime import verifier
        return getattr(verifier, name)
    if name == "VerifiedAgent":
        from runtime.navsim import VerifiedAgent
        return VerifiedAgent
    raise AttributeError(f"module 'runtime' has no attribute {name!r}")
