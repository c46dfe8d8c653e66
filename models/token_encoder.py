"""The torch side of a verification dataset's token cache (dataset/token_cache.py): every scene encoded once by a
frozen scene encoder (a mini-drivor planner's), whose weights travel with the tokens so that DriveVer, trained on
them, carries that same encoder (models/verifier_training.py).
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import torch

from parallel import Parallel
from parallel.threads import fixed_threads

ENCODER_FILE = "encoder.pt"  # the encoder's weights inside its cache folder


class TorchSceneEncoder:
    """The token cache's encoder callable: {camera: RGB uint8} -> (scene tokens, d) float32, via the runtime
    preprocessing, on `threads` torch threads in whichever process it runs (None: that process's setting)."""

    def __init__(self, encoder, device: str = "cpu", threads: int | None = None):
        from models.planners import preprocessing

        self.encoder = encoder.to(device).eval()
        self.device = device
        self.threads = threads
        self.pre = preprocessing(encoder.cfg)

    def __call__(self, images: dict) -> np.ndarray:
        if self.threads is not None and torch.get_num_threads() != self.threads:
            torch.set_num_threads(self.threads)
        with torch.no_grad():
            x = torch.from_numpy(self.pre(images))[None].to(self.device)
            return self.encoder(x)[0].float().cpu().numpy()


def cache_tokens(*, data: str | os.PathLike, split: str, encoder: str | os.PathLike, out: str | os.PathLike,
                 device: str, threads: int, parallel: Parallel, progress: bool) -> dict:
    """Encode every scene of the verification dataset `out` (built from `split` of `data`) once with the frozen
    encoder of `encoder` (a mini-drivor checkpoint or an encoder file), resuming per log; write the encoder beside
    the tokens. `threads`: torch threads of each local worker (0: one per core, shared among them). Returns the
    cache summary (+ "seconds", "encoder_checksum")."""
    from dataset.token_cache import build_token_cache, cache_dir, token_shape
    from models.planners import load_encoder, save_encoder

    model, checksum = load_encoder(encoder)
    cfg = model.cfg
    t0 = time.time()
    per_worker = fixed_threads(threads, parallel.workers if parallel.backend == "local" else 1)
    summary = build_token_cache(out, data, split, TorchSceneEncoder(model, device, per_worker), checksum,
                                cameras=tuple(cfg.camera_order), token_shape=token_shape(cfg), progress=progress,
                                parallel=parallel)
    save_encoder(cache_dir(out, checksum) / ENCODER_FILE, model.cpu(), source=str(encoder))
    return {**summary, "seconds": time.time() - t0, "encoder_checksum": checksum}


def find_token_cache(dataset: str | os.PathLike, encoder: str | os.PathLike | None) -> tuple[str, Path]:
    """(checksum, cache folder) of the dataset's token cache: the given encoder's, or the only one there."""
    from dataset.token_cache import cache_dir
    from scenes.atomic import read_json

    if encoder is not None:
        from models.planners import load_encoder

        _, checksum = load_encoder(encoder)
        d = cache_dir(dataset, checksum)
        if not (d / "index.json").is_file():
            raise FileNotFoundError(f"{dataset} has no token cache of encoder {checksum[:16]} ({encoder}); run "
                                    f"`drivever cache-tokens --encoder {encoder} --out {dataset} ...` first")
        return checksum, d
    found = sorted((Path(dataset) / "token_cache").glob("*/index.json"))
    if len(found) != 1:
        raise ValueError(f"{dataset} has {len(found)} token caches; name the encoder with --encoder")
    return read_json(found[0])["encoder_checksum"], found[0].parent
