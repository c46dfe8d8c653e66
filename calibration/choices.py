"""The named choices of INT8 calibration, importable without onnx or onnxruntime (the command line lists them)."""
from __future__ import annotations

METHODS = ("minmax", "percentile", "entropy")  # activation-range calibration of the static configurations
HEAD_CHOICES = ("auto", "int8", "fp32")  # INT8 heads (static, dynamic, blockwise): each kind where faster, all, none
