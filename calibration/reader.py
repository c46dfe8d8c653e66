"""`CalibrationDataReader`s over a split: real rendered scenes through the runtime's own preprocessing.

`EncoderReader` yields `{"images": (1, 4, 3, H, W) float32}` made by `runtime.preprocess.Preprocessing` from the
manifest (the same code the Verifier and training use). `HeadsReader` yields the heads' four inputs: scene
tokens from the FP32 encoder on the same scenes, the scene's candidates padded to a fixed N
(`data.fixed_candidates`), the ego status and the one-hot command.
"""
from __future__ import annotations

import numpy as np
from onnxruntime.quantization import CalibrationDataReader

from calibration.data import SceneSample, fixed_candidates
from runtime.contract import (COMMAND, EGO_STATUS, IMAGES, N_COMMANDS, SCENE_KV, SCENE_TOKENS, STATUS_DIM,
                              TRAJECTORY)


class EncoderReader(CalibrationDataReader):
    """Encoder feeds, preprocessed lazily (a paper-size sample is 37 MB); `rewind()` restarts."""

    def __init__(self, samples: list[SceneSample], preprocessing):
        self.samples = list(samples)
        self.preprocessing = preprocessing
        self._i = 0

    def __len__(self) -> int:
        return len(self.samples)

    def feed(self, i: int) -> dict[str, np.ndarray]:
        x = self.preprocessing(self.samples[i].images)  # (4, 3, H, W) float32
        return {IMAGES: np.ascontiguousarray(x[None], dtype=np.float32)}

    def get_next(self):
        if self._i >= len(self.samples):
            return None
        self._i += 1
        return self.feed(self._i - 1)

    def rewind(self) -> None:
        self._i = 0


def encode_all(path, reader: EncoderReader, threads: int | None) -> list[np.ndarray]:
    """Scene tokens (S, D) of every sample of `reader` from the encoder graph file `path` (one session)."""
    from runtime.session import inference_session, session_options

    sess = inference_session(path, session_options(threads, memory_arena=False))
    return [sess.run(None, reader.feed(i))[0][0] for i in range(len(reader))]


def scene_kv_all(path, tokens: list[np.ndarray], threads: int | None) -> list[np.ndarray]:
    """Each scene's shared K/V from the scene_kv graph file `path` (shared-K/V onnx_dirs)."""
    from runtime.session import inference_session, session_options

    sess = inference_session(path, session_options(threads, memory_arena=False))
    return [sess.run(None, {SCENE_TOKENS: np.ascontiguousarray(t.reshape(1, *t.shape[-2:]), np.float32)})[0]
            for t in tokens]


def head_feeds(tokens: np.ndarray, sample: SceneSample, candidates: np.ndarray,
               scene_kv: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The heads' four inputs for one scene: tokens (1, S, D) (or, for shared-K/V heads, `scene_kv`), candidates
    (N, 8, 3), ego status, one-hot command."""
    command = np.zeros((1, N_COMMANDS), np.float32)
    command[0, sample.command] = 1.0
    scene = {SCENE_KV: scene_kv} if scene_kv is not None else \
        {SCENE_TOKENS: np.ascontiguousarray(tokens.reshape(1, *tokens.shape[-2:]), dtype=np.float32)}
    return {**scene,
            TRAJECTORY: np.ascontiguousarray(candidates, dtype=np.float32),
            EGO_STATUS: sample.ego_status.reshape(1, STATUS_DIM).astype(np.float32),
            COMMAND: command}


class HeadsReader(CalibrationDataReader):
    """Feeds of confidence.onnx / refinement.onnx with a fixed candidate count `n_candidates`."""

    def __init__(self, samples: list[SceneSample], tokens: list[np.ndarray], n_candidates: int = 16, seed: int = 0,
                 scene_kv: list[np.ndarray] | None = None):
        if len(tokens) != len(samples) or (scene_kv is not None and len(scene_kv) != len(samples)):
            raise ValueError(f"{len(tokens)} token sets for {len(samples)} samples")
        kv = scene_kv if scene_kv is not None else [None] * len(samples)
        self.feeds = [head_feeds(t, s, fixed_candidates(s.candidates, n_candidates, seed + i), k)
                      for i, (t, s, k) in enumerate(zip(tokens, samples, kv))]
        self._i = 0

    def __len__(self) -> int:
        return len(self.feeds)

    def get_next(self):
        if self._i >= len(self.feeds):
            return None
        self._i += 1
        return self.feeds[self._i - 1]

    def rewind(self) -> None:
        self._i = 0
