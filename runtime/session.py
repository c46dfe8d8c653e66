"""ONNX Runtime sessions as the project opens them: one place for threads, spinning, memory and optimisation.

    from runtime.session import inference_session, session_options
    sess = inference_session(path, session_options(threads=2))                 # the Verifier's settings
    sess = inference_session(path, session_options(2, memory_arena=False))     # activations freed after each run

Every session runs sequentially with one inter-op thread and `threads` intra-op threads (None: onnxruntime's
default, one per physical core). Spinning is off unless asked for: on 2 cores shared with the planner (or
anything else), busy-waiting workers steal the CPU from the next stage.
"""
from __future__ import annotations

import os
from typing import Sequence

import onnxruntime as ort

OPTIMIZATION_LEVELS = {
    "none": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,  # tensors keep their exported names
    "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
    "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
}
CPU = ("CPUExecutionProvider",)


def session_options(threads: int | None = None, *, spinning: bool = False, memory_arena: bool = True,
                    optimization: str = "all", optimized_model_path: str | os.PathLike | None = None,
                    quiet: bool = False) -> ort.SessionOptions:
    """The SessionOptions of one session.

    Args:
        threads: intra-op threads (None: onnxruntime's default).
        spinning: let the intra-op workers busy-wait between calls.
        memory_arena: False: no CPU arena and no memory pattern (whose one block per call would hold the whole
            peak again), so each run's activations go back to the OS when it ends. An arena keeps its largest run,
            one per session (~7.5 GB for the paper encoder).
        optimization: the graph optimisation level, one of OPTIMIZATION_LEVELS.
        optimized_model_path: save the graph onnxruntime runs (after its load-time fusions) there.
        quiet: log errors only (no warnings, e.g. the "hardware specific" notice of level "all").
    """
    if threads is not None and (not isinstance(threads, int) or isinstance(threads, bool) or threads < 1):
        raise ValueError(f"threads must be None or an integer >= 1, got {threads!r}")
    if optimization not in OPTIMIZATION_LEVELS:
        raise ValueError(f"optimization {optimization!r} is not one of {tuple(OPTIMIZATION_LEVELS)}")
    so = ort.SessionOptions()
    so.graph_optimization_level = OPTIMIZATION_LEVELS[optimization]
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    if threads is not None:
        so.intra_op_num_threads = threads
    if not memory_arena:
        so.enable_cpu_mem_arena = False
        so.enable_mem_pattern = False
    if optimized_model_path is not None:
        so.optimized_model_filepath = str(optimized_model_path)
    if quiet:
        so.log_severity_level = 3
    return so


def inference_session(model: str | os.PathLike | bytes, options: ort.SessionOptions | None = None,
                      providers: Sequence[str] | None = None) -> ort.InferenceSession:
    """A session of a graph file (or a serialized model) with `options` (default `session_options()`) on
    `providers` (default the CPU)."""
    return ort.InferenceSession(model if isinstance(model, bytes) else str(model),
                                sess_options=options if options is not None else session_options(),
                                providers=list(providers) if providers is not None else list(CPU))
