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
        return {"images": np.ascontiguousarray(x[None], dtype=np.float32)}

    def get_next(self):
        if self._i >= len(self.samples):
            return None
        self._i += 1
        return self.feed(self._i - 1)

    def rewind(self) -> None:
        self._i = 0


def head_feeds(tokens: np.ndarray, sample: SceneSample, candidates: np.ndarray) -> dict[str, np.ndarray]:
    command = np.zeros((1, 4), np.float32)
    command[0, sample.command] = 1.0
    return {"scene_tokens": np.ascontiguousarray(tokens.reshape(1, *tokens.shape[-2:]), dtype=np.float32),
            "trajectory": np.ascontiguousarray(candidates, dtype=np.float32),
            "ego_status": sample.ego_status.reshape(1, 4).astype(np.float32),
            "command": command}


class HeadsReader(CalibrationDataReader):
    """Feeds of confidence.onnx / refinement.onnx with a fixed candidate count `n_candidates`."""

    def __init__(self, samples: list[SceneSample], tokens: list[np.ndarray], n_candidates: int = 16, seed: int = 0):
        if len(tokens) != len(samples):
            raise ValueError(f"{len(tokens)} token sets for {len(samples)} samples")
        self.feeds = [head_feeds(t, s, fixed_candidates(s.candidates, n_candidates, seed + i))
                      for i, (t, s) in enumerate(zip(tokens, samples))]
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
