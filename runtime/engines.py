"""The inference engines a Verifier runs its graphs on: ONNX Runtime (always) and OpenVINO (optional extra).

    graphs = open_graphs(manifest, "int8", "openvino", threads=2)   # graph name -> runner
    (tokens,) = graphs["encoder"].run(["scene_tokens"], {"images": x})

Both engines read the same ONNX files of the onnx_dir and are checked against the same manifest signatures. A
runner has ONNX Runtime's `run(output_names, feeds) -> list[np.ndarray]`; for ONNX Runtime it is the
`InferenceSession` itself (runtime/session.py), for OpenVINO an `OpenVinoGraph`.

OpenVINO (`pip install ".[openvino]"`) is imported only when a graph is opened with it, so the core install stays
numpy + onnxruntime + OpenCV. Its CPU plugin compiles each graph with the LATENCY hint, one stream, the given
thread count and `inference_precision`: "f32" (the default: every float operation in FP32, so its FP32 scene
tokens agree with ONNX Runtime's to ~1e-6) or "bf16" (float operations in bfloat16 where the CPU has AVX-512 BF16
or AMX: faster, with errors like a lower precision's; INT8 kernels stay INT8). The encoder's batch axis is fixed to
the one scene a Verifier encodes (a static shape lets OpenVINO plan the whole graph); the heads keep the candidate
axis dynamic and are compiled a second time for one candidate (STATIC_CANDIDATES), the end-to-end case, where the
static graph ran ~1.5 ms against ~2.3 ms dynamic per head on a 2-core Zen 5.
"""
from __future__ import annotations

import os
import threading
from typing import Any, Mapping, Sequence

import numpy as np

from runtime.contract import HEAD_GRAPHS, IMAGES, TRAJECTORY
from runtime.manifest import Manifest, TensorSpec, check_session_signature

ONNXRUNTIME = "onnxruntime"
OPENVINO = "openvino"
ENGINES = (ONNXRUNTIME, OPENVINO)
AUTO = "auto"  # the faster of the installed engines, measured when the Verifier loads (runtime/verifier.py)
ENGINE_CHOICES = ENGINES + (AUTO,)
INFERENCE_PRECISIONS = ("f32", "bf16")  # how an engine computes the float (not quantized) operations
STATIC_CANDIDATES = (1,)  # OpenVINO: candidate counts the heads are also compiled for with static shapes
OPENVINO_EXTRA = 'pip install ".[openvino]"'
_OV_TYPES = {"f32": "float32", "f16": "float16", "f64": "float64", "i64": "int64", "i32": "int32", "u8": "uint8",
             "i8": "int8", "boolean": "bool", "bf16": "bfloat16"}
_CORE: list = []  # the process's one openvino.Core, made on first use
_CORE_LOCK = threading.Lock()


def check_engine(engine: str, inference_precision: str = "f32") -> None:
    """ValueError unless `engine` is one of ENGINE_CHOICES and `inference_precision` one it offers."""
    if engine not in ENGINE_CHOICES:
        raise ValueError(f"engine {engine!r} is not one of {ENGINE_CHOICES}")
    if inference_precision not in INFERENCE_PRECISIONS:
        raise ValueError(f"inference_precision {inference_precision!r} is not one of {INFERENCE_PRECISIONS}")
    if engine == ONNXRUNTIME and inference_precision != "f32":
        raise ValueError(f"inference_precision {inference_precision!r} needs engine 'openvino' (or 'auto'): ONNX "
                         "Runtime's CPU provider computes float operations in f32 only")


def parse_engine(spec: str) -> tuple[str, str]:
    """An engine spec -> (engine, inference precision): "onnxruntime", "openvino", "auto", or any of them with
    ":bf16" / ":f32" (e.g. "openvino:bf16"); ValueError naming the bad spec."""
    name, _, ip = str(spec).partition(":")
    try:
        check_engine(name, ip or "f32")
    except ValueError as e:
        raise ValueError(f"engine spec {spec!r}: {e} (expected ENGINE[:PRECISION], ENGINE one of {ENGINE_CHOICES}, "
                         f"PRECISION one of {INFERENCE_PRECISIONS})") from None
    return name, ip or "f32"


def openvino_module():
    """The `openvino` package, or an ImportError that says how to install it."""
    try:
        import openvino
    except ImportError as e:
        raise ImportError(f"engine 'openvino' needs the openvino package ({OPENVINO_EXTRA}): {e}") from None
    return openvino


def openvino_available() -> bool:
    """Whether `openvino` can be imported here (it is imported to find out)."""
    try:
        openvino_module()
    except ImportError:
        return False
    return True


def installed_engines() -> tuple[str, ...]:
    """ENGINES that this environment can run: onnxruntime, and openvino where its package is installed."""
    return (ONNXRUNTIME,) + ((OPENVINO,) if openvino_available() else ())


def engine_version(engine: str) -> str:
    """The version of an engine's package (imports it)."""
    if engine == ONNXRUNTIME:
        import onnxruntime

        return onnxruntime.__version__
    if engine == OPENVINO:
        return openvino_module().__version__
    raise ValueError(f"engine {engine!r} is not one of {ENGINES}")


def _core():
    with _CORE_LOCK:
        if not _CORE:
            _CORE.append(openvino_module().Core())
        return _CORE[0]


def _ov_spec(port) -> TensorSpec:
    shape = tuple(d.get_length() if d.is_static else "?" for d in port.get_partial_shape())
    t = port.get_element_type().get_type_name()
    return TensorSpec(port.get_any_name(), _OV_TYPES.get(t, t), shape)


def _same(listed: tuple[TensorSpec, ...], got: tuple[TensorSpec, ...]) -> bool:
    """`got` (OpenVINO: a dynamic axis reads "?", its name is not kept) matches the manifest's `listed` specs."""
    if len(listed) != len(got):
        return False
    for a, b in zip(listed, got):
        if a.name != b.name or a.dtype != b.dtype or len(a.shape) != len(b.shape):
            return False
        for x, y in zip(a.shape, b.shape):
            if (isinstance(x, str)) != (y == "?") or (not isinstance(x, str) and x != y):
                return False
    return True


def _fmt(specs) -> str:
    return "(" + ", ".join(f"{s.name}: {s.dtype}{list(s.shape)}" for s in specs) + ")"


class OpenVinoGraph:
    """One graph compiled by OpenVINO's CPU plugin, run like an ONNX Runtime session (`run(names, feeds)`).

    Thread-safe: each call takes an idle infer request of the compiled model (or makes one when all are busy) and
    gives it back, so concurrent callers never share one and the requests kept are at most the calls that ever ran
    at once (each holds its activation buffers: memory stays flat over any number of calls)."""

    def __init__(self, path: str | os.PathLike, listed_inputs: tuple[TensorSpec, ...],
                 listed_outputs: tuple[TensorSpec, ...], *, threads: int | None, inference_precision: str,
                 static_shapes: Mapping[str, Sequence[int]] | None = None, static_n: Sequence[int] = ()):
        """static_shapes: {input: shape} fixed before compiling; static_n: trajectory counts N that also get a
        graph compiled with N fixed (used when a call's trajectory has that N)."""
        core = _core()
        model = core.read_model(str(path))
        ins = tuple(_ov_spec(p) for p in model.inputs)
        outs = tuple(_ov_spec(p) for p in model.outputs)
        if not (_same(listed_inputs, ins) and _same(listed_outputs, outs)):
            raise ValueError(f"{path}: graph signature {_fmt(ins)} -> {_fmt(outs)} (OpenVINO) differs from the "
                             f"manifest's {_fmt(listed_inputs)} -> {_fmt(listed_outputs)}")
        if static_shapes:
            model.reshape({k: list(v) for k, v in static_shapes.items()})
        config: dict[str, Any] = {"PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": 1,
                                  "INFERENCE_PRECISION_HINT": inference_precision}
        if threads is not None:
            config["INFERENCE_NUM_THREADS"] = int(threads)
        self.path = str(path)
        self.compiled = core.compile_model(model, "CPU", config)
        self._names = [s.name for s in listed_outputs]
        self._static: dict[int, Any] = {}
        for n in static_n:
            fixed = model.clone()
            traj = next(p for p in fixed.inputs if p.get_any_name() == TRAJECTORY)
            fixed.reshape({TRAJECTORY: [n, *[d.get_length() for d in list(traj.get_partial_shape())[1:]]]})
            self._static[n] = core.compile_model(fixed, "CPU", config)
        self._ports = {id(c): {p.get_any_name(): p for p in c.outputs} for c in (self.compiled, *self._static.values())}
        self._idle: dict[int, list] = {id(c): [] for c in (self.compiled, *self._static.values())}
        self._lock = threading.Lock()
        self.requests = 0  # infer requests made so far: the most calls that ever ran at once, per compiled graph

    def run(self, output_names: Sequence[str] | None, feeds: Mapping[str, np.ndarray]) -> list[np.ndarray]:
        """The outputs `output_names` (None: all, in the graph's order) for `feeds` {input name: array}, copied out
        of the request's buffers."""
        traj = feeds.get(TRAJECTORY)
        compiled = self._static.get(traj.shape[0], self.compiled) if traj is not None else self.compiled
        idle = self._idle[id(compiled)]
        with self._lock:
            req = idle.pop() if idle else None
            if req is None:
                self.requests += 1
        if req is None:
            req = compiled.create_infer_request()
        try:
            res = req.infer(dict(feeds), share_inputs=True, share_outputs=False)
            ports = self._ports[id(compiled)]
            return [np.asarray(res[ports[n]]) for n in (output_names or self._names)]
        finally:
            with self._lock:
                idle.append(req)

    def get_outputs(self) -> list[TensorSpec]:
        """The output specs, in the graph's order (as an ONNX Runtime session's get_outputs names them)."""
        return [_ov_spec(p) for p in self.compiled.outputs]


def open_graphs(m: Manifest, precision: str, engine: str, *, threads: int | None, inference_precision: str = "f32",
                providers: Sequence[str] | None = None, spinning: bool = False, memory_arena: bool = True,
                head_threads: int | None = None) -> dict[str, Any]:
    """Every graph of `precision` (manifest.graph_names) opened with `engine` and checked against the manifest.

    head_threads: intra-op threads of the two head graphs (None: `threads`, like the others). providers, spinning
    and memory_arena are ONNX Runtime's (runtime/session.py); OpenVINO takes threads and inference_precision."""
    if engine not in ENGINES:
        raise ValueError(f"engine {engine!r} is not one of {ENGINES}")
    check_engine(engine, inference_precision)
    out: dict[str, Any] = {}
    if engine == ONNXRUNTIME:
        from runtime.session import inference_session, session_options

        so = session_options(threads, spinning=spinning, memory_arena=memory_arena)
        so_heads = so if head_threads is None else session_options(head_threads, spinning=spinning,
                                                                   memory_arena=memory_arena)
        for g in m.graph_names:
            sess = inference_session(m.graph_path(precision, g), so_heads if g in HEAD_GRAPHS else so, providers)
            check_session_signature(m, precision, g, sess)
            out[g] = sess
        return out
    openvino_module()  # a clear ImportError before any file is read
    for g in m.graph_names:
        e = m.graphs[precision][g]
        static = {IMAGES: (1, len(m.camera_order), 3, *m.image_size)} if g == "encoder" else None
        n_threads = head_threads if head_threads is not None and g in HEAD_GRAPHS else threads
        out[g] = OpenVinoGraph(m.graph_path(precision, g), e.inputs, e.outputs, threads=n_threads,
                               inference_precision=inference_precision, static_shapes=static,
                               static_n=STATIC_CANDIDATES if g in HEAD_GRAPHS else ())
    return out
