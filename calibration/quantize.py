"""One graph FP32 -> INT8 with onnxruntime.quantization, following docs/onnx-notes.md section 3.

Static QDQ, activations uint8 / weights int8 (U8S8, `reduce_range=False`: the CPU has VNNI), only MatMul/Gemm
quantized, their outputs left in float (`OpTypesToExcludeOutputQuantization`, so ORT fuses each into one integer
kernel with float output), the activation x activation attention MatMuls (Q K^T, P V) and the first/last layers
kept in float via `nodes_to_exclude`. The graph is pre-processed (`quant_pre_process`: symbolic shape inference +
ORT optimisation) first and node names are read from the pre-processed graph. `mode="dynamic"` (`quantize_dynamic`,
weights int8, activation scales at run time) is the encoder's last fallback and one kind of INT8 heads.

`mode="blockwise"` is for the heads: every weight MatMul not excluded becomes ORT's `MatMulNBits` with 8-bit
weights, one symmetric scale per `block_size` input features of each output column, computed in int8 with each
activation block quantized at run time (`accuracy_level` 4). Nothing is calibrated and no activation is clipped, so
it keeps the direction where static QDQ heads lose it on candidates outside the calibrated ranges
(docs/calibration/full-scale-direction-int8-heads.md); Gemm nodes (2-D inputs) stay in float.
"""
from __future__ import annotations

import collections
import logging
import os
import tempfile
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import onnx

from calibration.choices import METHODS
from calibration.streaming import STREAMING_METHODS, stream_ranges, write_cache

QUANT_OPS = ("MatMul", "Gemm")
MODES = ("static", "dynamic", "blockwise")
BLOCKWISE_OP = "MatMulNBits"  # com.microsoft: the blockwise graphs need ONNX Runtime's (or OpenVINO's) contrib op
SMALL_K = 32  # weight MatMuls with at most this many input features are "first layers" (embeddings of 3..24 numbers, LoRA-B)


@dataclass(frozen=True)
class QuantConfig:
    """How one graph is quantized; `name` identifies the configuration in reports."""

    name: str = "static"
    mode: str = "static"  # "static" (QDQ, calibrated), "dynamic" or "blockwise" (weight-only blocks, see above)
    method: str = "minmax"  # static only: minmax | percentile | entropy
    per_channel: bool = False
    exclude_attention: bool = True  # keep activation x activation MatMuls in float
    exclude_first_last: bool = True  # keep the input embeddings (K <= SMALL_K) and the output layer in float
    float_outputs: bool = True  # MatMul/Gemm outputs not re-quantized
    percentile: float = 99.999
    extra_exclude: tuple[str, ...] = ()  # more node names to keep in float (e.g. from the QDQ debugger)
    streaming: bool = True  # minmax / percentile ranges folded in per sample (calibration/streaming.py), bounded memory
    block_size: int = 32  # blockwise only: input features per weight scale (a power of 2, >= 16)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode {self.mode!r} is not one of {MODES}")
        b = self.block_size
        if not (isinstance(b, int) and not isinstance(b, bool) and b >= 16 and b & (b - 1) == 0):
            raise ValueError(f"block_size must be a power of 2 >= 16, got {self.block_size!r}")
        if self.method not in METHODS:
            raise ValueError(f"method {self.method!r} is not one of {METHODS}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["extra_exclude"] = list(self.extra_exclude)
        return d


def preprocess(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """`quant_pre_process` (symbolic shape inference, ORT basic optimisation, ONNX shape inference)."""
    from onnxruntime.quantization.shape_inference import quant_pre_process

    dst = Path(dst)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            quant_pre_process(str(src), str(dst), skip_symbolic_shape=False)
        except Exception:  # symbolic shape inference fails on some dynamo Expand patterns: ONNX inference only
            quant_pre_process(str(src), str(dst), skip_symbolic_shape=True)
    return dst


def _weight_names(model: onnx.ModelProto) -> set[str]:
    names = {i.name for i in model.graph.initializer}
    names |= {o for n in model.graph.node if n.op_type == "Constant" for o in n.output}
    return names


def _weight_k(model: onnx.ModelProto, node: onnx.NodeProto) -> int | None:
    """Inner dimension K of a MatMul/Gemm whose B is an initializer (None otherwise)."""
    inits = {i.name: i for i in model.graph.initializer}
    if len(node.input) < 2 or node.input[1] not in inits:
        return None
    dims = list(inits[node.input[1]].dims)
    if len(dims) != 2:
        return None
    trans_b = any(a.name == "transB" and a.i for a in node.attribute) if node.op_type == "Gemm" else False
    return dims[1] if trans_b else dims[0]


def attention_matmuls(model: onnx.ModelProto) -> list[str]:
    """MatMul nodes with no constant operand (Q K^T and P V of every attention)."""
    weights = _weight_names(model)
    return [n.name for n in model.graph.node
            if n.op_type == "MatMul" and not any(i in weights for i in n.input[:2])]


def output_layers(model: onnx.ModelProto) -> list[str]:
    """The weight MatMul/Gemm nodes nearest to each graph output (walking back through non-matmul ops)."""
    producer = {o: n for n in model.graph.node for o in n.output}
    found, seen = [], set()
    stack = [o.name for o in model.graph.output]
    while stack:
        t = stack.pop()
        n = producer.get(t)
        if n is None or n.name in seen:
            continue
        seen.add(n.name)
        if n.op_type in QUANT_OPS and _weight_k(model, n) is not None:
            found.append(n.name)
            continue
        stack.extend(n.input)
    return found


def input_layers(model: onnx.ModelProto) -> list[str]:
    """Weight MatMul/Gemm nodes with K <= SMALL_K: embeddings of the raw trajectory/status/command (and LoRA-B)."""
    return [n.name for n in model.graph.node
            if n.op_type in QUANT_OPS and (_weight_k(model, n) or 10**9) <= SMALL_K]


def exclusions(model: onnx.ModelProto, cfg: QuantConfig) -> dict[str, list[str]]:
    out = {"attention": attention_matmuls(model) if cfg.exclude_attention else [],
           "first_last": sorted(set(input_layers(model)) | set(output_layers(model))) if cfg.exclude_first_last else [],
           "extra": list(cfg.extra_exclude)}
    return out


def quantize_graph(fp32_path: str | os.PathLike, out_path: str | os.PathLike, cfg: QuantConfig,
                   reader=None, pre_path: str | os.PathLike | None = None) -> dict[str, Any]:
    """Quantize one graph; returns what was excluded, op counts and sizes. `reader` is needed for static mode."""
    from onnxruntime.quantization import (CalibrationMethod, QuantFormat, QuantType, quantize_dynamic,
                                          quantize_static)

    fp32_path, out_path = Path(fp32_path), Path(out_path)
    streamed = None
    with tempfile.TemporaryDirectory(dir=out_path.parent) as tmp:
        pre = Path(pre_path) if pre_path is not None else preprocess(fp32_path, Path(tmp) / "pre.onnx")
        model = onnx.load(str(pre))
        excl = exclusions(model, cfg)
        exclude = sorted({n for v in excl.values() for n in v})
        tmp_out = Path(tmp) / "q.onnx"
        logging.getLogger().setLevel(logging.WARNING)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if cfg.mode == "blockwise":
                quantize_blockwise(pre, tmp_out, exclude, cfg.block_size)
            elif cfg.mode == "dynamic":
                quantize_dynamic(str(pre), str(tmp_out), op_types_to_quantize=list(QUANT_OPS), per_channel=cfg.per_channel,
                                 reduce_range=False, weight_type=QuantType.QInt8, nodes_to_exclude=exclude,
                                 extra_options={"MatMulConstBOnly": True})
            else:
                if reader is None:
                    raise ValueError("static quantization needs a CalibrationDataReader")
                method = {"minmax": CalibrationMethod.MinMax, "entropy": CalibrationMethod.Entropy,
                          "percentile": CalibrationMethod.Percentile}[cfg.method]
                extra: dict[str, Any] = {}
                if cfg.float_outputs:
                    extra["OpTypesToExcludeOutputQuantization"] = list(QUANT_OPS)
                if cfg.method == "percentile":
                    extra["CalibPercentile"] = cfg.percentile
                if hasattr(reader, "rewind"):
                    reader.rewind()
                cache = None
                if cfg.streaming and cfg.method in STREAMING_METHODS:
                    ranges, streamed = stream_ranges(pre, reader, QUANT_OPS, exclude, cfg.method, cfg.percentile)
                    cache = write_cache(ranges, cfg.method, Path(tmp) / "ranges.json")
                    reader = None  # quantize_static reads the ranges from the cache instead of calibrating
                quantize_static(str(pre), str(tmp_out), reader, calibration_cache_path=cache,
                                quant_format=QuantFormat.QDQ,
                                op_types_to_quantize=list(QUANT_OPS), per_channel=cfg.per_channel,
                                reduce_range=False, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                                nodes_to_exclude=exclude, calibrate_method=method, extra_options=extra)
        q = onnx.load(str(tmp_out))
        os.replace(tmp_out, out_path)
    ops = collections.Counter(n.op_type for n in q.graph.node)
    n_matmul = sum(1 for n in model.graph.node if n.op_type in QUANT_OPS)
    quantized = ops[BLOCKWISE_OP] if cfg.mode == "blockwise" else n_matmul - len(exclude)
    return {"config": cfg.to_dict(), "file": out_path.name, "excluded": excl,
            "streaming_calibration": streamed,
            "matmul_gemm_total": n_matmul, "matmul_gemm_quantized": quantized,
            "ops": {k: ops[k] for k in ("QuantizeLinear", "DequantizeLinear", "DynamicQuantizeLinear",
                                        "MatMulInteger", "ConvInteger", BLOCKWISE_OP) if ops.get(k)},
            "bytes": {"fp32": fp32_path.stat().st_size, "int8": out_path.stat().st_size}}


def quantize_blockwise(src: Path, dst: Path, exclude: list[str], block_size: int) -> None:
    """8-bit blockwise weights on every weight MatMul of `src` but `exclude` (MatMulNBits, int8 compute)."""
    from onnxruntime.quantization.matmul_nbits_quantizer import DefaultWeightOnlyQuantConfig, MatMulNBitsQuantizer

    algo = DefaultWeightOnlyQuantConfig(block_size=block_size, is_symmetric=True, accuracy_level=4, bits=8)
    q = MatMulNBitsQuantizer(onnx.load(str(src)), bits=8, block_size=block_size, is_symmetric=True,
                             accuracy_level=4, nodes_to_exclude=list(exclude), op_types_to_quantize=("MatMul",),
                             algo_config=algo)
    q.process()
    onnx.save(q.model.model, str(dst))
