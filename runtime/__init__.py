"""DriveVer's edge runtime: numpy + onnxruntime + opencv only; everything it needs is in the onnx_dir's manifest.

    from runtime import Verifier
    v = Verifier(onnx_dir)                      # precision, threads, threshold, alpha, providers are options
    r = v.refine(images, ego_status, command, trajectory)
    tokens = v.encode(images); r = v.refine(None, ego_status, command, trajectory, scene_tokens=tokens)
"""
from runtime.navsim import VerifiedAgent
from runtime.preprocess import Preprocessing, read_rgb
from runtime.verifier import RefineResult, UntrainedModelWarning, Verifier

__all__ = ["Preprocessing", "RefineResult", "UntrainedModelWarning", "VerifiedAgent", "Verifier", "read_rgb"]
