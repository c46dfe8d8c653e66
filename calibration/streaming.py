"""Memory-bounded static calibration: activation ranges folded in sample by sample, never all held at once.

ORT's histogram calibrators (Percentile, Entropy) keep every calibrated tensor of every sample until the end and
stack them, so memory grows with the sample count times the activation size (the paper-size encoder ran out of
24 GB at 3 samples). Here one session outputs only the tensors the quantizer needs (the float, non-constant
inputs of the MatMul/Gemm nodes that get quantized), and each sample's outputs are reduced into running state
and dropped before the next sample runs:

- minmax: running min / max per tensor (one pass);
- percentile: pass 1 the running max |x|, pass 2 a fixed-edge histogram of |x| (`bins` counts per tensor),
  then the `percentile` of |x| -> the symmetric range (-t, t), as ORT's Percentile calibrator (symmetric) does.

The ranges are written as ORT's calibration cache and `quantize_static` reads them (`calibration_cache_path`),
so the quantizer itself is unchanged. `peak_buffered_bytes` is the largest set of outputs held at once: one
sample's, whatever the sample count.
"""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import onnx

STREAMING_METHODS = ("minmax", "percentile")
DEFAULT_BINS = 2048


def calibrated_tensors(model: onnx.ModelProto, op_types, exclude) -> list[str]:
    """Float, non-constant inputs of the `op_types` nodes not in `exclude`: the activations QDQ quantizes."""
    consts = {i.name for i in model.graph.initializer}
    consts |= {o for n in model.graph.node if n.op_type == "Constant" for o in n.output}
    floats = {vi.name for vi in list(model.graph.value_info) + list(model.graph.input) + list(model.graph.output)
              if vi.type.tensor_type.elem_type == onnx.TensorProto.FLOAT}
    out: list[str] = []
    for n in model.graph.node:
        if n.op_type in op_types and n.name not in exclude:
            for t in n.input[:2]:
                if t and t in floats and t not in consts and t not in out:
                    out.append(t)
    return out


def _session(model: onnx.ModelProto, tensors: list[str], threads: int | None):
    from runtime.session import inference_session, session_options

    m = onnx.ModelProto()
    m.CopyFrom(model)
    have = {o.name for o in m.graph.output}
    for t in tensors:
        if t not in have:
            m.graph.output.append(onnx.helper.make_empty_tensor_value_info(t))
    # no optimisation: the tensors keep their names; no arena: one sample's activations at a time, freed after each run
    so = session_options(threads, memory_arena=False, optimization="none")
    with tempfile.TemporaryDirectory() as tmp:  # a file, so models above 2 GB of protobuf still load
        path = Path(tmp) / "augmented.onnx"
        onnx.save(m, str(path))
        return inference_session(path, so)


class StreamingStats:
    """Running per-tensor state; `update` takes one sample's outputs and keeps none of them."""

    def __init__(self, tensors: list[str], method: str, bins: int = DEFAULT_BINS):
        if method not in STREAMING_METHODS:
            raise ValueError(f"method {method!r} is not one of {STREAMING_METHODS}")
        self.tensors, self.method, self.bins = list(tensors), method, int(bins)
        self.lo = dict.fromkeys(self.tensors, np.inf)
        self.hi = dict.fromkeys(self.tensors, -np.inf)
        self.hist: dict[str, np.ndarray] | None = None
        self.samples = 0
        self.peak_buffered_bytes = 0

    def update(self, outputs: dict[str, np.ndarray]) -> None:
        self.peak_buffered_bytes = max(self.peak_buffered_bytes, sum(a.nbytes for a in outputs.values()))
        if self.hist is None:
            for t in self.tensors:
                a = outputs[t]
                self.lo[t] = min(self.lo[t], float(np.min(a)))
                self.hi[t] = max(self.hi[t], float(np.max(a)))
            self.samples += 1
        else:
            for t in self.tensors:
                top = max(abs(self.lo[t]), abs(self.hi[t])) or 1.0
                self.hist[t] += np.histogram(np.abs(outputs[t]), bins=self.bins, range=(0.0, top))[0]

    def start_histograms(self) -> None:
        self.hist = {t: np.zeros(self.bins, np.int64) for t in self.tensors}

    def ranges(self, percentile: float = 99.999) -> dict[str, tuple[float, float]]:
        if self.method == "minmax":
            return {t: (self.lo[t], self.hi[t]) for t in self.tensors}
        if self.hist is None:
            raise ValueError("percentile ranges need the histogram pass (start_histograms, then update again)")
        out = {}
        for t in self.tensors:
            top = max(abs(self.lo[t]), abs(self.hi[t])) or 1.0
            c = np.cumsum(self.hist[t])
            i = int(np.searchsorted(c, c[-1] * percentile / 100.0))
            thr = top * min(i + 1, self.bins) / self.bins  # upper edge of the bin holding the percentile
            out[t] = (-thr, thr)
        return out


def stream_ranges(model_path, reader, op_types, exclude=(), method: str = "minmax", percentile: float = 99.999,
                  bins: int = DEFAULT_BINS, threads: int | None = None) -> tuple[dict[str, tuple[float, float]],
                                                                               dict[str, Any]]:
    """Ranges of the quantized MatMul/Gemm inputs over every sample of `reader` (one or two passes)."""
    model = onnx.load(str(model_path))
    tensors = calibrated_tensors(model, set(op_types), set(exclude))
    if not tensors:
        raise ValueError(f"{model_path}: no float activation feeds a {sorted(op_types)} node to calibrate")
    sess = _session(model, tensors, threads)
    del model
    names = [o.name for o in sess.get_outputs()]
    idx = [names.index(t) for t in tensors]
    stats = StreamingStats(tensors, method, bins)
    passes = 1 if method == "minmax" else 2
    for p in range(passes):
        if p == 1:
            stats.start_histograms()
        if hasattr(reader, "rewind"):
            reader.rewind()
        while (feed := reader.get_next()) is not None:
            outs = sess.run(None, feed)
            stats.update({t: outs[i] for t, i in zip(tensors, idx)})
            del outs
    if stats.samples == 0:
        raise ValueError("the calibration reader yielded no samples")
    return stats.ranges(percentile), {"method": method, "samples": stats.samples, "tensors": len(tensors),
                                      "passes": passes, "peak_buffered_bytes": stats.peak_buffered_bytes}


def write_cache(ranges: dict[str, tuple[float, float]], method: str, path) -> Path:
    """ORT's calibration-cache JSON (quantize_static(calibration_cache_path=...) loads it instead of calibrating)."""
    from onnxruntime.quantization.calibrate import CalibrationMethod, TensorData, TensorsData, save_tensors_data

    cm = {"minmax": CalibrationMethod.MinMax, "percentile": CalibrationMethod.Percentile}[method]
    data = {t: TensorData(lowest=np.array(lo, np.float32), highest=np.array(hi, np.float32))
            for t, (lo, hi) in ranges.items()}
    save_tensors_data(TensorsData(cm, data), path)
    return Path(path)
