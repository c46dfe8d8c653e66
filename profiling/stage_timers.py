"""The timed stages of the verifier as zero-argument callables, shared by `drivever profile` and perf/.

Stages: the Verifier's own (runtime.contract.STAGES but "total": preprocess = decode + resize + normalise of 4
JPEGs, encoder, confidence(N), refinement(N)), then heads(N) (confidence + refinement with reused scene tokens,
encoder skipped), e2e_closed (whole `refine` from JPEG paths with the gate closed: no candidate refined) and
e2e_open (every candidate refined).
"""
from __future__ import annotations

import itertools
from typing import Any, Callable

import numpy as np

from profiling.synthetic_inputs import COMMAND, EGO, GATE_CLOSED, GATE_OPEN, candidates
from runtime.contract import STAGES as RUNTIME_STAGES

VERIFIER_STAGES = tuple(s for s in RUNTIME_STAGES if s != "total")  # what `RefineResult.timings` times, one by one
STAGES = VERIFIER_STAGES + ("heads", "e2e_closed", "e2e_open")
N_STAGES = ("confidence", "refinement", "heads", "e2e_closed", "e2e_open")  # depend on the candidate count
NEW_SCENE_HEADS = "heads_new_scene"  # heads as "heads", but new scene tokens every call (compare's extra row)


class VerifierStages:
    """Callables over one `Verifier` (a precision, a thread count, an engine) for given JPEG paths.

    Only the Verifier's public API is used: the gate is opened (threshold 0) or closed (threshold 1) per call.
    `engine` is an engine spec (runtime.engines.parse_engine: "onnxruntime", "openvino", "openvino:bf16", "auto");
    `concurrent_heads` is the Verifier's, taken by ONNX Runtime only (other engines run their heads as usual).
    A shared-K/V Verifier keeps the last scene's K/V, so NEW_SCENE_HEADS runs on a second Verifier of the same
    settings: its new scenes would otherwise make every `heads` call that follows remake the K/V too.
    """

    def __init__(self, onnx_dir, precision: str = "fp32", threads: int = 2, images: dict | None = None,
                 engine: str = "onnxruntime", concurrent_heads: bool = False):
        from runtime import Verifier
        from runtime.engines import ONNXRUNTIME, parse_engine

        name, inference_precision = parse_engine(engine)
        self._open = lambda: Verifier(onnx_dir, precision=precision, threads=threads, engine=name,
                                      inference_precision=inference_precision,
                                      concurrent_heads=concurrent_heads and name == ONNXRUNTIME)
        self.verifier = self._open()
        self._new_scene_verifier = None
        self.manifest = self.verifier.manifest
        self.images = images
        self._x = self.verifier.preprocess(images) if images is not None else \
            np.zeros((len(self.manifest.camera_order), 3, *self.manifest.image_size), np.float32)
        self._tokens = self.verifier.encode(self._x)

    def make(self, stage: str, n: int = 1) -> Callable[[], Any]:
        v, tok, traj = self.verifier, self._tokens, candidates(n)
        if stage == "preprocess":
            return lambda: v.preprocess(self.images)
        if stage == "encoder":
            x = self._x
            return lambda: v.encode(x)
        if stage == "confidence":
            return lambda: v.confidence(tok, EGO, COMMAND, traj)
        if stage == "refinement":
            return lambda: v.direction(tok, EGO, COMMAND, traj)
        if stage == "heads":
            return lambda: v.refine(None, EGO, COMMAND, traj, scene_tokens=tok, threshold=GATE_OPEN)
        if stage == NEW_SCENE_HEADS:  # a different scene every call (a shared-K/V Verifier remakes the K/V)
            scenes = itertools.cycle((tok, tok + np.float32(1e-3)))
            if self.manifest.scene_kv_shape is not None:
                if self._new_scene_verifier is None:
                    self._new_scene_verifier = self._open()
                v = self._new_scene_verifier
            return lambda: v.refine(None, EGO, COMMAND, traj, scene_tokens=next(scenes), threshold=GATE_OPEN)
        if stage == "e2e_closed":
            return lambda: v.refine(self.images, EGO, COMMAND, traj, threshold=GATE_CLOSED)
        if stage == "e2e_open":
            return lambda: v.refine(self.images, EGO, COMMAND, traj, threshold=GATE_OPEN)
        raise ValueError(f"unknown stage {stage!r}, expected one of {STAGES + (NEW_SCENE_HEADS,)}")


class TorchStages:
    """Torch eager of the same weights (a checkpoint, resized to the onnx_dir's image size when needed)."""

    def __init__(self, checkpoint, onnx_dir, threads: int = 2, images: dict | None = None):
        import torch

        from models.checkpoint import load_checkpoint
        from models.trajectory_encoder import command_one_hot
        from models.verifier import ConfidenceGraph, EncoderGraph, RefinementGraph
        from runtime.manifest import read_manifest
        from runtime.preprocess import Preprocessing

        torch.set_num_threads(threads)
        m = read_manifest(onnx_dir)
        self.manifest = m
        model = load_checkpoint(checkpoint).model.eval()
        if tuple(model.cfg.image_size) != tuple(m.image_size):
            from export.onnx_export import resize_encoder

            model = resize_encoder(model, m.image_size)
        self.torch = torch
        self.g = {"encoder": EncoderGraph(model).eval(), "confidence": ConfidenceGraph(model).eval(),
                  "refinement": RefinementGraph(model).eval()}
        self.pre = Preprocessing.from_manifest(m)
        self.images = images
        x = self.pre(images) if images is not None else np.zeros((len(m.camera_order), 3, *m.image_size), np.float32)
        self.x = torch.from_numpy(x)[None]
        with torch.inference_mode():
            self.tokens = self.g["encoder"](self.x)
        self.ego = torch.from_numpy(EGO)[None]
        self.cmd = command_one_hot(torch.tensor([COMMAND]))  # (1, N_COMMANDS)
        self.threshold = m.threshold

    def make(self, stage: str, n: int = 1) -> Callable[[], Any]:
        torch = self.torch
        traj = torch.from_numpy(candidates(n))
        g, tok, ego, cmd = self.g, self.tokens, self.ego, self.cmd

        def run(fn):
            def f():
                with torch.inference_mode():
                    return fn()
            return f

        if stage == "preprocess":
            return lambda: self.pre(self.images)
        if stage == "encoder":
            return run(lambda: g["encoder"](self.x))
        if stage in ("confidence", "refinement"):
            return run(lambda: g[stage](tok, traj, ego, cmd))
        if stage == "heads":
            return run(lambda: (g["confidence"](tok, traj, ego, cmd), g["refinement"](tok, traj, ego, cmd)))
        if stage in ("e2e_closed", "e2e_open"):
            def e2e():
                x = torch.from_numpy(self.pre(self.images))[None]
                t = g["encoder"](x)
                p = g["confidence"](t, traj, ego, cmd)
                if stage == "e2e_open":
                    return g["refinement"](t, traj, ego, cmd)
                return p
            return run(e2e)
        raise ValueError(f"unknown stage {stage!r}, expected one of {STAGES}")


def time_calls(fn: Callable[[], Any], rounds: int, warmup: int = 3, max_seconds: float | None = None) -> list[float]:
    """Raw wall times [s] of `rounds` calls after `warmup` calls (stops early after max_seconds, >= 3 rounds)."""
    import time

    for _ in range(warmup):
        fn()
    out = []
    t_end = None if max_seconds is None else time.perf_counter() + max_seconds
    for _ in range(rounds):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
        if t_end is not None and time.perf_counter() > t_end and len(out) >= 3:
            break
    return out
