"""A tiny DriveVer with lively random weights (a module, not conftest, so that tests can import it at any time)."""
from __future__ import annotations


def lively_tiny(seed: int = 0):
    """Tiny preset with random weights that make the scene tokens depend on the images (LayerScale 1 etc.)."""
    import torch

    from models.config import tiny
    from models.verifier import DriveVer, liven_random_weights

    torch.manual_seed(seed)
    model = DriveVer(tiny()).eval()
    return liven_random_weights(model)
