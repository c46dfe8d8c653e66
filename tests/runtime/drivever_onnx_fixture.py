"""A tiny exported DriveVer (one per test session, shared by tests/export and tests/runtime) and rendered images.

The tiny model gets "lively" random weights (LayerScale 1, visible scene registers, non-zero LoRA) so that the
scene tokens depend on the images; at their init values the encoder would be almost constant and a parity
test would prove little.
"""
from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
RENDER_SIZE = (320, 180)  # (W, H) [px] of the rendered cameras: not the model's, so the resize is exercised
_CACHE: dict = {}


def lively_model(refine_target: str = "direction", seed: int = 0):
    import torch

    from models.config import tiny
    from models.verifier import DriveVer, liven_random_weights

    torch.manual_seed(seed)
    model = DriveVer(replace(tiny(), refine_target=refine_target)).eval()
    return liven_random_weights(model)


def rendered_images(size=RENDER_SIZE) -> dict:
    """{camera: (H, W, 3) uint8 RGB}: a straight road with lane markings and a box ahead, from the default rig."""
    from scenes.render import Box, Marking, RenderWorld, Surface, TrafficLight, default_rig, render_rig

    if ("images", size) in _CACHE:
        return _CACHE[("images", size)]
    road = Surface(np.array([[-60.0, -6.0], [80.0, -6.0], [80.0, 6.0], [-60.0, 6.0]]), "road")
    walk = Surface(np.array([[-60.0, 6.0], [80.0, 6.0], [80.0, 9.0], [-60.0, 9.0]]), "sidewalk")
    markings = (Marking(np.array([[-60.0, 0.0], [80.0, 0.0]]), "dashed_white"),
                Marking(np.array([[-60.0, -5.8], [80.0, -5.8]]), "solid_white"))
    boxes = (Box(14.0, 1.5, 0.1, 4.5, 1.9, 1.6, "vehicle", (200, 30, 30)),
             Box(-10.0, -3.0, 0.0, 4.2, 1.8, 1.5, "vehicle", (30, 30, 200)),
             Box(6.0, 7.5, 0.0, 0.6, 0.6, 1.8, "pedestrian", (40, 160, 40)))
    world = RenderWorld(surfaces=(road, walk), markings=markings, boxes=boxes,
                        lights=(TrafficLight(30.0, -7.0, np.pi, "red"),))
    images = render_rig(world, (0.0, 0.0, 0.0), default_rig(*size))
    _CACHE[("images", size)] = images
    return images


def tiny_onnx_dir(tmp_path_factory) -> Path:
    """Checkpoint of the lively tiny model, exported by `python export/to_onnx.py` (once per session)."""
    if "tiny" in _CACHE:
        return _CACHE["tiny"]
    from models.checkpoint import save_checkpoint

    root = tmp_path_factory.mktemp("tiny_export")
    ckpt = root / "V.pt"
    save_checkpoint(ckpt, lively_model())
    out = root / "onnx"
    proc = subprocess.run([sys.executable, str(REPO / "export" / "to_onnx.py"), "--checkpoint", str(ckpt),
                           "--out", str(out), "--profile", "tiny"], capture_output=True, text=True, cwd=REPO)
    if proc.returncode != 0:
        raise RuntimeError(f"to_onnx.py failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    _CACHE["tiny"] = out
    _CACHE["tiny_ckpt"] = ckpt
    return out


def tiny_checkpoint(tmp_path_factory) -> Path:
    tiny_onnx_dir(tmp_path_factory)
    return _CACHE["tiny_ckpt"]
