"""Torch checkpoint -> onnx_dir (three ONNX graphs + manifest.json); see export/to_onnx.py."""
from export.onnx_export import PROFILES, export_model, export_onnx

__all__ = ["PROFILES", "export_model", "export_onnx"]
