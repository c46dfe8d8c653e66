"""Per-scene random streams of the dataset build, independent of order, workers and shards."""
from __future__ import annotations

import hashlib

import numpy as np


def token_seed(seed: int, token: str, stream: str) -> np.random.Generator:
    """A random stream derived from (seed, token, stream name) only: independent of order, workers and shards."""
    digest = hashlib.sha256(f"{token}\0{stream}".encode()).digest()
    words = [int.from_bytes(digest[i:i + 4], "little") for i in range(0, 16, 4)]
    return np.random.default_rng(np.random.SeedSequence([int(seed)] + words))
