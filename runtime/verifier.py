"""`Verifier(onnx_dir)`: encoder -> confidence gate -> refinement (only for gated-in candidates), on ONNX Runtime
or OpenVINO (runtime/engines.py)."""
from __future__ import annotations

import math
import os
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np
import onnxruntime as ort

from runtime.contract import (COMMAND, EGO_STATUS, IMAGES, SCENE_KV, SCENE_KV_GRAPH, SCENE_TOKENS, STAGES,
                              TRAJECTORY, wrap_heading)
from runtime.engines import AUTO, ONNXRUNTIME, check_engine, installed_engines, open_graphs, openvino_module
from runtime.manifest import (
    Manifest,
    check_alpha,
    check_threshold,
    read_manifest,
    verify_files,
)
from runtime.preprocess import ImageLike, Preprocessing

# Per-candidate status values of a RefineResult.
PASSED = "passed"  # p <= threshold: returned unchanged
REFINED = "refined"  # p > threshold: moved by the refinement output
NONFINITE_CONFIDENCE = "non-finite confidence"  # the gate's output was NaN/inf: returned unchanged
NONFINITE_REFINEMENT = "non-finite refinement"  # the refinement output (or the moved poses) was NaN/inf: unchanged
STATUSES = (PASSED, REFINED, NONFINITE_CONFIDENCE, NONFINITE_REFINEMENT)

_GPU_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider")
_WARNED_UNTRAINED: set[str] = set()  # onnx_dirs already warned about in this process
_WARN_LOCK = threading.Lock()


class UntrainedModelWarning(UserWarning):
    """The onnx_dir holds random weights (export/to_onnx.py --random-weights): fine for timing, not for driving."""


def warn_if_untrained(m: Manifest) -> bool:
    """Warn once per process and onnx_dir when the manifest says `trained: false`; True when it does."""
    if m.raw.get("trained", True) is not False:
        return False
    key = str(m.path.resolve())
    with _WARN_LOCK:
        first = key not in _WARNED_UNTRAINED
        _WARNED_UNTRAINED.add(key)
    if first:
        seed = (m.raw.get("source_checkpoint") or {}).get("seed")
        warnings.warn(f"{m.path.parent}: random weights (seed {seed}), not a trained model: its confidences and "
                      "directions are meaningless; use it for latency profiling only", UntrainedModelWarning,
                      stacklevel=3)
    return True


@dataclass(frozen=True)
class RefineResult:
    """Output of `Verifier.refine` for N candidates (shapes lose the N axis when one (8, 3) trajectory came in).

    No array holds a non-finite value: a candidate whose model output was not finite keeps its input trajectory,
    reads confidence 0.0 (= passed through), `failed` is True and `status` says which output failed.
    """

    trajectory: np.ndarray  # (N, 8, 3) float32: refined where `refined`, else the input
    confidence: np.ndarray  # (N,) float32 p in [0, 1], "this candidate needs correcting"
    refined: np.ndarray  # (N,) bool: gated in and moved
    failed: np.ndarray  # (N,) bool: a model output was non-finite; the input was returned
    status: tuple[str, ...]  # (N,) one of STATUSES per candidate
    timings: dict[str, float] = field(default_factory=dict)  # [ms] per stage (STAGES); 0 for a stage not run
    threshold: float = math.nan  # the p_th used
    alpha: float = math.nan  # the step used ("direction" models)

    @property
    def gated_in(self) -> np.ndarray:
        """(N,) bool: p > threshold (refined or failed in refinement)."""
        s = np.asarray(self.status, dtype=object).reshape(np.shape(self.refined))
        return (s == REFINED) | (s == NONFINITE_REFINEMENT)


def available_providers() -> list[str]:
    return list(ort.get_available_providers())


def resolve_providers(providers: str | Sequence[str] | None) -> list[str]:
    """None: CPU only; "auto": TensorRT, CUDA when this onnxruntime has them, then CPU; or an explicit list."""
    have = available_providers()
    if providers is None:
        return ["CPUExecutionProvider"]
    if isinstance(providers, str):
        if providers != "auto":
            providers = [providers]
        else:
            return [p for p in _GPU_PROVIDERS if p in have] + ["CPUExecutionProvider"]
    providers = list(providers)
    bad = [p for p in providers if p not in have]
    if bad or not providers:
        raise ValueError(f"execution providers {bad or providers} are not available in this onnxruntime "
                         f"({ort.__version__}); available: {have}")
    return providers


class Verifier:
    """DriveVer's ONNX graphs, run by ONNX Runtime or OpenVINO; thread-safe (the graphs are opened once and shared).

    The graphs are the encoder, the confidence gate and the refinement, each loadable on its own; an onnx_dir
    exported with shared scene K/V (manifest "scene_kv", `shared_scene_kv` True) adds a fourth, which projects the
    scene tokens into both heads' cross-attention keys/values once per scene (its time counts in the
    "confidence" stage). Public API: `preprocess`, `encode`, `confidence`, `direction` and `refine`, whose
    keyword-only `threshold=` / `alpha=` change the gate for one call (`refine(..., threshold=0.0)` refines every
    candidate, `threshold=1.0` none), so one Verifier serves every gate setting.
    """

    def __init__(self, onnx_dir: str | os.PathLike, precision: str = "fp32", threads: int | None = None,
                 threshold: float | None = None, alpha: float | None = None,
                 providers: str | Sequence[str] | None = None, source_hw: tuple[int, int] | None = None,
                 spinning: bool = False, memory_arena: bool = True, engine: str = ONNXRUNTIME,
                 inference_precision: str = "f32", concurrent_heads: bool = False):
        """Load and check an onnx_dir.

        Args:
            precision: a precision listed in the manifest ("fp32"; "int8" once calibration added it).
            threads: intra-op threads per session (None: onnxruntime's default, one per physical core), and the
                cameras preprocessed at once (None: one per CPU, at most one per camera).
            threshold, alpha: override the manifest's p_th and step.
            providers: None (CPU), "auto" (TensorRT / CUDA when available, then CPU) or a list of provider names.
            source_hw: (H, W) [px] every decoded camera image must have (1080, 1920 for NAVSIM); None accepts any
                size >= 16x16.
            spinning: let ORT's worker threads busy-wait between calls. Off by default: on 2 cores shared with
                the planner (or anything else) spinning workers steal the CPU from the next stage; measured on the
                shared 2-core VM, gate-open end to end went from ~460 to ~150 ms with spinning off.
            memory_arena: keep each session's activation memory in ORT's arena between calls (the default: no
                allocation per call). False frees it when a call ends, for tools that hold several large-image
                Verifiers at once (calibration's accuracy report at the paper size: each arena would otherwise
                keep its encoder's multi-GB peak).
            engine: "onnxruntime" (the default), "openvino" (the optional extra `pip install ".[openvino]"`, the
                same graphs compiled by OpenVINO's CPU plugin) or "auto": the installed engine that runs one
                gate-open scene fastest, measured here on zeros (a few calls of each; `engine_choice` holds the
                times); `engine` then names the one chosen. providers, spinning and memory_arena are ONNX
                Runtime's and are not used by OpenVINO.
            inference_precision: "f32" (the default) or "bf16": OpenVINO computes the float operations in
                bfloat16 where the CPU has it (INT8 kernels stay INT8); faster, not bit-equal to f32. ONNX
                Runtime takes "f32" only.
            concurrent_heads: ONNX Runtime only: run each head graph on one intra-op thread and, for a single
                candidate, the refinement beside the gate on a second thread (its output is used only when the
                gate opens): one candidate then costs about the slower head instead of both (measured per CPU
                class by `python perf/concurrent_heads.py`, docs/perf/heads-*.md). More candidates run one head
                after the other as usual. Off by default: a closed gate still pays the refinement's CPU, which a
                planner on the other core may need. OpenVINO ran two graphs at once no faster than one after the
                other, so engine "openvino" (or "auto") refuses it.
        """
        self.manifest: Manifest = read_manifest(onnx_dir)
        m = self.manifest
        self.trained = not warn_if_untrained(m)
        if precision not in m.graphs:
            raise ValueError(f"precision {precision!r} is not in {m.path} (available: {list(m.graphs)}); "
                             "INT8 graphs are added by calibration")
        if threads is not None and (not isinstance(threads, int) or isinstance(threads, bool) or threads < 1):
            raise ValueError(f"threads must be None or an integer >= 1, got {threads!r}")
        self.precision = precision
        self.threads = threads
        self.threshold = m.threshold if threshold is None else check_threshold(threshold)
        self.alpha = m.alpha if alpha is None else check_alpha(alpha)
        self.refine_target = m.refine_target
        self.camera_order = m.camera_order
        pre_threads = threads or max(1, min(len(m.camera_order), os.cpu_count() or 1))
        self.preprocessing = Preprocessing.from_manifest(m, source_hw, pre_threads)
        check_engine(engine, inference_precision)
        if engine != ONNXRUNTIME and providers is not None:
            raise ValueError(f"providers {providers!r} are ONNX Runtime's; engine {engine!r} takes none")
        self.providers = resolve_providers(providers)
        self.inference_precision = inference_precision
        verify_files(m, precision)
        self.shared_scene_kv = m.scene_kv_shape is not None
        if not isinstance(concurrent_heads, bool):
            raise ValueError(f"concurrent_heads must be True or False, got {concurrent_heads!r}")
        if concurrent_heads and engine != ONNXRUNTIME:
            raise ValueError(f"concurrent_heads needs engine 'onnxruntime', got {engine!r} (OpenVINO runs two head "
                             "graphs at once no faster than one after the other)")
        self.concurrent_heads = concurrent_heads
        opts = dict(threads=threads, inference_precision=inference_precision, providers=self.providers,
                    spinning=spinning, memory_arena=memory_arena, head_threads=1 if concurrent_heads else None)
        if engine == AUTO:
            engine, self.engine_choice, self._sessions = _fastest(m, precision, opts)
        else:  # engine_choice None: the engine was named, not measured
            self.engine_choice, self._sessions = None, open_graphs(m, precision, engine, **opts)
        self.engine = engine
        self._out = {g: [o.name for o in self._sessions[g].get_outputs()] for g in m.graph_names}
        self._kv_last: tuple[bytes, np.ndarray] | None = None  # (scene tokens, their K/V): one scene remembered
        # concurrent_heads: the refinement of a single candidate runs here while the caller runs the gate
        self._beside = ThreadPoolExecutor(max_workers=os.cpu_count() or 1, thread_name_prefix="drivever-refinement") \
            if concurrent_heads else None

    def __repr__(self) -> str:
        return (f"Verifier({str(self.manifest.path.parent)!r}, precision={self.precision!r}, engine={self.engine!r}, "
                f"threshold={self.threshold}, alpha={self.alpha}, refine_target={self.refine_target!r})")

    # ------------------------------------------------------------------ stages
    def preprocess(self, images: Mapping[str, ImageLike]) -> np.ndarray:
        """{camera: RGB uint8 array or image path} -> (n_cameras, 3, H, W) float32 (see runtime.preprocess)."""
        return self.preprocessing(images)

    def encode(self, images: Mapping[str, ImageLike] | np.ndarray) -> np.ndarray:
        """Camera images, or the (n_cameras, 3, H, W) array `preprocess` made of them -> scene tokens
        (n_scene_tokens, token_dim) float32, reusable via refine(scene_tokens=)."""
        if isinstance(images, np.ndarray):
            return self._encode(self._check_preprocessed(images))
        return self._encode(self.preprocess(images))

    def confidence(self, scene_tokens: np.ndarray, ego_status, command, trajectory) -> np.ndarray:
        """Raw gate output p (N,) for (N, 8, 3) candidates (may hold NaN if the model misbehaves)."""
        return self._run_head("confidence", *self._head_inputs(scene_tokens, ego_status, command, trajectory))

    def direction(self, scene_tokens: np.ndarray, ego_status, command, trajectory) -> np.ndarray:
        """Raw refinement output (N, 8, 3) for (N, 8, 3) candidates ((1, 8, 3) for one (8, 3)), no gate: the unit direction u of a
        "direction" model (refine moves by alpha * u), the residual [m, m, rad] of a "residual" one (may hold NaN
        if the model misbehaves)."""
        return self._run_head("refinement", *self._head_inputs(scene_tokens, ego_status, command, trajectory))

    # ------------------------------------------------------------------ the verb
    def refine(self, images: Mapping[str, ImageLike] | None, ego_status, command, trajectory,
               scene_tokens: np.ndarray | None = None, *, threshold: float | None = None,
               alpha: float | None = None) -> RefineResult:
        """Gate every candidate, refine the gated-in ones.

        Args:
            images: {camera: RGB uint8 (H, W, 3) array or image path} for every camera of the manifest; None when
                `scene_tokens` is given.
            ego_status: (vx, vy, ax, ay) [m/s, m/s^2], shape (4,) or (1, 4).
            command: int 0..3 (left, straight, right, unknown) or a one-hot (4,) vector.
            trajectory: (8, 3) or (N, 8, 3) rear-axle poses (x [m], y [m], heading [rad]).
            scene_tokens: tokens from `encode`; the encoder is skipped.
            threshold: p_th for this call only (a number in [0, 1]; default the Verifier's `threshold`):
                a candidate is refined when p > threshold, so 1.0 closes the gate for every finite p.
            alpha: step along u for this call only (a finite number >= 0; default the Verifier's `alpha`);
                "direction" models move by alpha * u, "residual" models by their output (alpha is recorded only).
                One Verifier serves any number of gate settings: nothing is reloaded.
        """
        threshold = self.threshold if threshold is None else check_threshold(threshold)
        alpha = self.alpha if alpha is None else check_alpha(alpha)
        t_start = time.perf_counter()
        timings = dict.fromkeys(STAGES, 0.0)
        traj, single = self._check_trajectory(trajectory)
        status_vec = self._check_status(ego_status)
        cmd = self._check_command(command)
        if scene_tokens is not None:
            if images is not None:
                raise ValueError("pass either images or scene_tokens, not both")
            tokens = self._check_tokens(scene_tokens)
        else:
            if images is None:
                raise ValueError("images is None and no scene_tokens were given")
            t0 = time.perf_counter()
            x = self.preprocess(images)
            t1 = time.perf_counter()
            tokens = self._encode(x)
            t2 = time.perf_counter()
            timings["preprocess"], timings["encoder"] = _ms(t1 - t0), _ms(t2 - t1)
            if not np.all(np.isfinite(tokens)):  # every candidate would be garbage: refuse, do not guess
                raise ValueError("the encoder produced non-finite scene tokens for these images")

        t0 = time.perf_counter()
        scene = self._scene(tokens)  # shared K/V: made once here, read by both heads
        n = traj.shape[0]
        beside = self._beside.submit(self._timed_head, "refinement", scene, status_vec, cmd, traj) \
            if self._beside is not None and n == 1 else None
        try:
            p = self._run_head("confidence", scene, status_vec, cmd, traj)
            timings["confidence"] = _ms(time.perf_counter() - t0)
        finally:
            ahead = beside.result() if beside is not None else None  # a refinement never outlives its call
        status = np.full(n, PASSED, dtype=object)
        finite_p = np.isfinite(p)
        status[~finite_p] = NONFINITE_CONFIDENCE
        gate = finite_p & (p > threshold)
        out = traj.copy()
        if gate.any():
            idx = np.flatnonzero(gate)
            if ahead is not None:  # one candidate, refined beside the gate: traj[idx] is traj
                step, timings["refinement"] = ahead
            else:
                step, timings["refinement"] = self._timed_head("refinement", scene, status_vec, cmd,
                                                               np.ascontiguousarray(traj[idx]))
            if self.refine_target == "direction":
                step = alpha * step  # unit u, scaled
            moved = traj[idx] + step  # "residual": metres / radians as is
            moved[..., 2] = wrap_heading(moved[..., 2])  # heading back to [-pi, pi)
            ok = np.all(np.isfinite(moved), axis=(1, 2))
            out[idx[ok]] = moved[ok]
            status[idx[ok]] = REFINED
            status[idx[~ok]] = NONFINITE_REFINEMENT
        confidence = np.where(finite_p, p, 0.0).astype(np.float32)
        refined = status == REFINED
        failed = (status == NONFINITE_CONFIDENCE) | (status == NONFINITE_REFINEMENT)
        timings["total"] = _ms(time.perf_counter() - t_start)
        if single:
            return RefineResult(out[0], confidence[0], refined[0], failed[0], (str(status[0]),), timings,
                                threshold, alpha)
        return RefineResult(out, confidence, refined, failed, tuple(str(s) for s in status), timings,
                            threshold, alpha)

    # ------------------------------------------------------------------ graphs
    def _encode(self, x: np.ndarray) -> np.ndarray:
        (tokens,) = self._sessions["encoder"].run(self._out["encoder"], {IMAGES: x[None]})
        return tokens[0]

    def _scene(self, tokens: np.ndarray) -> dict[str, np.ndarray]:
        """The heads' scene input: the tokens, or (shared K/V onnx_dirs) their keys/values for both heads, made
        by the K/V graph once per scene (the last scene's are kept, so calls that reuse its tokens skip it)."""
        if not self.shared_scene_kv:
            return {SCENE_TOKENS: tokens[None]}
        key = tokens.tobytes()
        last = self._kv_last  # one read: another thread may replace it
        if last is None or last[0] != key:
            kv = self._sessions[SCENE_KV_GRAPH].run(self._out[SCENE_KV_GRAPH], {SCENE_TOKENS: tokens[None]})[0]
            last = self._kv_last = (key, kv)
        return {SCENE_KV: last[1]}

    def _timed_head(self, graph: str, scene, status_vec, cmd, traj) -> tuple[np.ndarray, float]:
        """(`_run_head`'s output, its wall time [ms])."""
        t0 = time.perf_counter()
        out = self._run_head(graph, scene, status_vec, cmd, traj)
        return out, _ms(time.perf_counter() - t0)

    def _run_head(self, graph: str, scene, status_vec, cmd, traj) -> np.ndarray:
        """One head graph; `scene` is `_scene(tokens)` or the tokens themselves."""
        if isinstance(scene, np.ndarray):
            scene = self._scene(scene)
        feeds = {**scene, TRAJECTORY: traj, EGO_STATUS: status_vec, COMMAND: cmd}
        return self._sessions[graph].run(self._out[graph], feeds)[0]

    # ------------------------------------------------------------------ input checks
    def _head_inputs(self, scene_tokens, ego_status, command, trajectory) -> tuple[np.ndarray, ...]:
        return (self._check_tokens(scene_tokens), self._check_status(ego_status), self._check_command(command),
                self._check_trajectory(trajectory)[0])

    def _check_preprocessed(self, x) -> np.ndarray:
        want = (len(self.camera_order), 3, *self.manifest.image_size)
        a = _float_array(IMAGES, x)
        if a.shape != want:
            raise ValueError(f"images has shape {a.shape}, expected {want} (n_cameras, 3, H, W) as returned by "
                             "Verifier.preprocess")
        return np.ascontiguousarray(a, dtype=np.float32)

    def _check_trajectory(self, trajectory) -> tuple[np.ndarray, bool]:
        m = self.manifest
        a = _float_array(TRAJECTORY, trajectory)
        if a.ndim == 2:
            a, single = a[None], True
        else:
            single = False
        if a.ndim != 3 or a.shape[1:] != (m.n_poses, m.pose_dim) or a.shape[0] < 1:
            raise ValueError(f"trajectory has shape {np.shape(trajectory)}, expected ({m.n_poses}, {m.pose_dim}) "
                             f"or (N, {m.n_poses}, {m.pose_dim}) with N >= 1")
        return np.ascontiguousarray(a, dtype=np.float32), single

    def _check_status(self, ego_status) -> np.ndarray:
        d = self.manifest.status_dim
        a = _float_array(EGO_STATUS, ego_status)
        if a.shape not in ((d,), (1, d)):
            raise ValueError(f"ego_status has shape {a.shape}, expected ({d},) or (1, {d}) = (vx, vy, ax, ay)")
        return np.ascontiguousarray(a.reshape(1, d), dtype=np.float32)

    def _check_command(self, command) -> np.ndarray:
        k = self.manifest.n_commands
        want = f"an int in 0..{k - 1} (left, straight, right, unknown) or a one-hot ({k},) vector"
        a = np.asarray(command)
        out = np.zeros((1, k), np.float32)
        if a.ndim == 0:
            if a.dtype.kind not in "iu":
                raise ValueError(f"command {command!r} has dtype {a.dtype}, expected {want}")
            if not 0 <= int(a) < k:
                raise ValueError(f"command {int(a)} is out of range, expected {want}")
            out[0, int(a)] = 1.0
            return out
        if a.shape not in ((k,), (1, k)) or a.dtype.kind not in "iubf":
            raise ValueError(f"command has shape {a.shape} and dtype {a.dtype}, expected {want}")
        flat = a.reshape(-1).astype(np.float64)
        if not np.all((flat == 0) | (flat == 1)) or flat.sum() != 1:
            raise ValueError(f"command {a.tolist()!r} is not one-hot, expected {want}")
        out[0] = flat
        return out

    def _check_tokens(self, scene_tokens) -> np.ndarray:
        m = self.manifest
        a = _float_array(SCENE_TOKENS, scene_tokens)
        if a.shape not in ((m.n_scene_tokens, m.token_dim), (1, m.n_scene_tokens, m.token_dim)):
            raise ValueError(f"scene_tokens has shape {a.shape}, expected ({m.n_scene_tokens}, {m.token_dim}) "
                             "as returned by Verifier.encode")
        return np.ascontiguousarray(a.reshape(m.n_scene_tokens, m.token_dim), dtype=np.float32)


AUTO_ROUNDS = 3  # timed gate-open scenes per engine when engine="auto" chooses (after one warm-up call each)


def _scene_call(m: Manifest, graphs: dict) -> Callable[[], list]:
    """One gate-open scene on zeros straight through `graphs`: encoder, (scene K/V,) confidence and refinement for
    one candidate, as `refine` runs them."""
    x = {IMAGES: np.zeros((1, len(m.camera_order), 3, *m.image_size), np.float32)}
    head = {TRAJECTORY: np.zeros((1, m.n_poses, m.pose_dim), np.float32),
            EGO_STATUS: np.zeros((1, m.status_dim), np.float32),
            COMMAND: np.eye(1, m.n_commands, 0, dtype=np.float32)}

    def call():
        tokens = graphs["encoder"].run(None, x)[0]
        scene = {SCENE_KV: graphs[SCENE_KV_GRAPH].run(None, {SCENE_TOKENS: tokens})[0]} if \
            m.scene_kv_shape is not None else {SCENE_TOKENS: tokens}
        return [graphs[g].run(None, {**scene, **head}) for g in ("confidence", "refinement")]
    return call


def _fastest(m: Manifest, precision: str, opts: dict) -> tuple[str, dict, dict]:
    """engine="auto": (the installed engine whose gate-open scene p50 is lowest, the record of the choice, its
    opened graphs; the other engine's are dropped).

    The record holds each engine's p50 [ms] (`ms`), the rounds and the reason in words. One engine installed:
    chosen without timing."""
    f32 = opts["inference_precision"] == "f32"
    engines = tuple(e for e in installed_engines() if f32 or e != ONNXRUNTIME)  # bf16: OpenVINO's only
    if not engines:
        openvino_module()  # ImportError: bf16 float math needs OpenVINO, which is not installed
    if len(engines) == 1:
        why = "the only installed engine (openvino is not installed)" if f32 else \
            f"the only engine with {opts['inference_precision']} float math"
        return engines[0], {"chosen": engines[0], "ms": {}, "rounds": 0, "reason": why}, \
            open_graphs(m, precision, engines[0], **opts)
    graphs = {e: open_graphs(m, precision, e, **opts) for e in engines}
    calls = {e: _scene_call(m, g) for e, g in graphs.items()}
    times: dict[str, list[float]] = {e: [] for e in engines}
    for c in calls.values():
        c()
    for r in range(AUTO_ROUNDS):
        for e in engines if r % 2 == 0 else engines[::-1]:  # alternate who goes first
            t0 = time.perf_counter()
            calls[e]()
            times[e].append(time.perf_counter() - t0)
    ms = {e: _ms(float(np.median(v))) for e, v in times.items()}
    chosen = min(ms, key=ms.get)
    return chosen, {"chosen": chosen, "ms": ms, "rounds": AUTO_ROUNDS,
                    "reason": "lowest p50 of one gate-open scene (encoder + both heads, one candidate) of "
                              + ", ".join(f"{e} {v:.1f} ms" for e, v in ms.items())}, graphs[chosen]


def _float_array(name: str, value) -> np.ndarray:
    """Any floating array -> float32, checked finite (also after the cast: 1e39 is inf in float32)."""
    try:
        a = np.asarray(value)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{name} is not a numeric array ({e})") from None
    if a.dtype.kind != "f":
        raise ValueError(f"{name} has dtype {a.dtype}, expected a floating-point array (float32 preferred)")
    with np.errstate(over="ignore"):
        a = a.astype(np.float32, copy=False)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf, or beyond the float32 range)")
    return a


def _ms(seconds: float) -> float:
    return seconds * 1e3
