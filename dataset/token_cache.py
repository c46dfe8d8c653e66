"""Scene-token cache: the frozen encoder's (T, D) tokens of every dataset scene, computed once, float16.

`DS/token_cache/<encoder checksum>/<log>.npz` holds `tokens` (S,) and `scene_tokens` (S, T, D) float16;
`index.json` beside them records the checksum, the camera order, the token shape and every file's sha256, and,
when the caller gives it, where the encoder's pretrained weights came from (`encoder_weights`: file name,
sha256, layout, as `models.pretrained.EncoderWeights.to_dict()` writes it; informational, the checksum keys).
(T, D) come from the encoder's config (`token_shape`: DrivoR's (64, 256), the tiny model's (64, 128)). The
builder takes any encoder callable (dict camera name -> RGB uint8 (H, W, 3) image) -> (T, D), so it does not
care whether the encoder is the torch model or an ONNX session. A log whose file is already complete is
skipped, so an interrupted build resumes.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from dataset.config import TOKEN_CACHE_FORMAT, DatasetConfig
from scenes.atomic import read_json, read_npz, read_npz_if_valid, str_array, write_json, write_npz
from dataset.reader import read_manifest
from parallel import Parallel, map_logs
from runtime.contract import CAMERA_ORDER
from runtime.manifest import sha256_file

_F16_MAX = float(np.finfo(np.float16).max)


def token_shape(encoder_config) -> tuple[int, int]:
    """(scene tokens, width) per scene of an encoder's model config (models.config.ModelConfig)."""
    return int(encoder_config.n_scene_tokens), int(encoder_config.d_model)


def cache_dir(dataset_dir: str | os.PathLike, encoder_checksum: str) -> Path:
    if not isinstance(encoder_checksum, str) or not encoder_checksum.strip():
        raise ValueError(f"encoder_checksum must be a non-empty string, got {encoder_checksum!r}")
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", encoder_checksum)[:64]
    return Path(dataset_dir) / "token_cache" / safe


def _dataset_tokens(dataset_dir: Path) -> tuple[dict[str, list[str]], DatasetConfig]:
    """(log name -> tokens of the dataset in shard order, the build's config)."""
    m = read_manifest(dataset_dir)
    out = {}
    for s in m["shards"]:
        a, _ = read_npz(dataset_dir / s["file"])
        out[s["log_name"]] = [str(t) for t in a["tokens"]]
    return out, DatasetConfig.from_dict(m["config"])


def _complete(path: Path, checksum: str, tokens: list[str]) -> bool:
    found = read_npz_if_valid(path)
    return (found is not None and found[1].get("encoder_checksum") == checksum
            and [str(t) for t in found[0]["tokens"]] == tokens)


def encode_scene(encoder: Callable, images: dict, token: str, shape: tuple[int, int]) -> np.ndarray:
    """Run the encoder on one scene and check its output: `shape` (tokens, width), finite, float16-safe."""
    out = np.asarray(encoder(images))
    if out.shape != tuple(shape):
        raise ValueError(f"encoder returned shape {out.shape} for scene {token}, expected {tuple(shape)}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"encoder returned non-finite tokens for scene {token}")
    if np.abs(out).max(initial=0.0) > _F16_MAX:
        raise ValueError(f"encoder tokens of scene {token} exceed the float16 range ({_F16_MAX})")
    return out.astype(np.float16)


@dataclass(frozen=True)
class _LogJob:
    data_root: str
    split: str
    log_name: str
    tokens: tuple[str, ...]
    config: dict
    cameras: tuple[str, ...]
    encoder: Callable
    encoder_checksum: str
    token_shape: tuple[int, int]
    out_path: str


def _encode_log(job: _LogJob) -> int:
    """Encode one log's dataset scenes and write its file (atomically); returns the scene count."""
    from scenes.loader import SceneLoader

    loader = SceneLoader(job.data_root, job.split, DatasetConfig.from_dict(job.config).scene_filter((job.log_name,)))
    out = np.zeros((len(job.tokens),) + job.token_shape, dtype=np.float16)
    for i, t in enumerate(job.tokens):
        images = loader.get_scene(t, camera_names=job.cameras).current_frame.cameras.images(job.cameras)
        out[i] = encode_scene(job.encoder, images, t, job.token_shape)
    write_npz(job.out_path, {"tokens": str_array(list(job.tokens)), "scene_tokens": out},
              {"format": TOKEN_CACHE_FORMAT, "encoder_checksum": job.encoder_checksum, "cameras": list(job.cameras),
               "log_name": job.log_name})
    return len(job.tokens)


def build_token_cache(dataset_dir: str | os.PathLike, data_root: str | os.PathLike, split: str,
                      encoder: Callable[[dict], np.ndarray], encoder_checksum: str, *,
                      token_shape: tuple[int, int], cameras: tuple[str, ...] = CAMERA_ORDER, progress: bool = True,
                      parallel: Parallel | None = None, encoder_weights: dict | None = None) -> dict:
    """Encode every scene of the dataset once (skipping logs already cached); returns a summary.

    token_shape: (tokens, width) the encoder returns per scene (`token_shape(encoder config)`).
    parallel: the backend (default: this process); with other processes the encoder must pickle.
    encoder_weights: provenance of the encoder's pretrained weights, recorded in index.json (None: keep what an
    earlier build of this cache recorded, if anything).
    """
    if encoder_weights is not None and not isinstance(encoder_weights, dict):
        raise ValueError(f"encoder_weights must be a dict (EncoderWeights.to_dict()), got "
                         f"{type(encoder_weights).__name__}")
    token_shape = tuple(int(v) for v in token_shape)
    if len(token_shape) != 2 or min(token_shape) < 1:
        raise ValueError(f"token_shape must be (tokens, width) >= 1, got {token_shape}")
    dataset_dir = Path(dataset_dir)
    if not callable(encoder):
        raise ValueError(f"encoder must be callable (dict camera -> image) -> {token_shape}, "
                         f"got {type(encoder).__name__}")
    cameras = tuple(cameras)
    d = cache_dir(dataset_dir, encoder_checksum)
    index_path = d / "index.json"
    index = read_json(index_path) if index_path.is_file() else None
    if index is not None and (index.get("encoder_checksum") != encoder_checksum or
                              tuple(index.get("cameras", ())) != cameras or
                              tuple(index.get("shape", ())) != token_shape):
        raise ValueError(f"{d} holds tokens of checksum {index.get('encoder_checksum')!r} with cameras "
                         f"{index.get('cameras')} and shape {index.get('shape')}, not {encoder_checksum!r} with "
                         f"{list(cameras)} and {list(token_shape)}")
    by_log, config = _dataset_tokens(dataset_dir)
    todo = {lg: ts for lg, ts in by_log.items() if not _complete(d / f"{lg}.npz", encoder_checksum, ts)}
    jobs = [_LogJob(os.path.abspath(data_root), split, lg, tuple(ts), config.to_dict(), cameras, encoder, encoder_checksum,
                    token_shape, os.path.abspath(d / f"{lg}.npz")) for lg, ts in todo.items()]
    map_logs(_encode_log, jobs, list(todo), parallel or Parallel(), desc="token cache", unit="scene",
             weights=[len(ts) for ts in todo.values()], progress=progress)
    files = {lg: sha256_file(d / f"{lg}.npz") for lg in by_log}
    record = {"format": TOKEN_CACHE_FORMAT, "encoder_checksum": encoder_checksum, "cameras": list(cameras),
              "shape": list(token_shape), "dtype": "float16", "scenes": sum(len(ts) for ts in by_log.values()),
              "files": files}
    weights = encoder_weights if encoder_weights is not None else (index or {}).get("encoder_weights")
    if weights is not None:  # absent otherwise, so an index without provenance keeps its bytes
        record["encoder_weights"] = weights
    write_json(index_path, record)
    return {"dir": str(d), "logs": len(by_log), "logs_encoded": len(todo),
            "scenes_encoded": sum(len(ts) for ts in todo.values()),
            "scenes": sum(len(ts) for ts in by_log.values())}


class TokenCache:
    """Read access to one encoder's cached scene tokens: `cache[token]` -> (T, D) float16 (`shape`)."""

    def __init__(self, dataset_dir: str | os.PathLike, encoder_checksum: str):
        d = cache_dir(dataset_dir, encoder_checksum)
        index = read_json(d / "index.json")
        if index.get("format") != TOKEN_CACHE_FORMAT or index.get("encoder_checksum") != encoder_checksum:
            raise ValueError(f"{d} is not a token cache of encoder {encoder_checksum!r}")
        self.cameras = tuple(index["cameras"])
        if "shape" not in index:
            raise ValueError(f"{d / 'index.json'} has no token shape; rebuild the cache with cache-tokens")
        self.shape = tuple(index["shape"])  # per scene: (tokens, width)
        self.encoder_weights = index.get("encoder_weights")  # provenance of the pretrained weights, or None
        self._rows: dict[str, tuple[int, int]] = {}
        self._arrays = []
        for lg in sorted(index["files"]):
            a, meta = read_npz(d / f"{lg}.npz")
            if meta.get("encoder_checksum") != encoder_checksum:
                raise ValueError(f"{d / lg}.npz was written by encoder {meta.get('encoder_checksum')!r}")
            self._arrays.append(a["scene_tokens"])
            for i, t in enumerate(a["tokens"]):
                self._rows[str(t)] = (len(self._arrays) - 1, i)

    @property
    def tokens(self) -> list[str]:
        return list(self._rows)

    def __len__(self) -> int:
        return len(self._rows)

    def __contains__(self, token: str) -> bool:
        return token in self._rows

    def __getitem__(self, token: str) -> np.ndarray:
        if token not in self._rows:
            raise KeyError(f"scene {token!r} is not in the token cache")
        f, i = self._rows[token]
        return self._arrays[f][i]

    def stack(self, tokens) -> np.ndarray:
        """(B, T, D) float16 for a list of tokens."""
        return np.stack([self[t] for t in tokens]) if len(tokens) else np.zeros((0,) + self.shape, np.float16)
