"""onnx_dirs for the perf suite, built on the fly from random-weight checkpoints of each profile.

The random weights are "lively" (LayerScale 1, visible scene registers, non-zero LoRA-B), so that the scene
tokens depend on the image; timing does not depend on the weights, the INT8 accuracy checks do. INT8 graphs are
calibrated on synthetic camera JPEGs fed through the runtime's preprocessing (the speed of an INT8 graph does not
depend on its scales; `drivever calibrate` is the real path, on rendered scenes).
"""
from __future__ import annotations

import hashlib
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# name -> (preset, image size (H, W) or None for the preset's / the export profile's)
QUICK_EDGE_SIZE = (112, 196)  # the edge architecture at a small image: the quick (CI) setting


def profile_spec(name: str):
    from export.onnx_export import PROFILES

    if name == "edge-small":
        return "paper", QUICK_EDGE_SIZE
    prof = PROFILES[name]
    return prof.preset, prof.image_size


def random_model(preset: str, image_size=None, seed: int = 0):
    import torch

    from models.config import PRESETS
    from models.verifier import DriveVer, liven_random_weights

    cfg = PRESETS[preset]()
    if image_size is not None:
        cfg = replace(cfg, image_size=tuple(image_size))
    torch.manual_seed(seed)
    model = DriveVer(cfg).eval()
    return liven_random_weights(model)


def synthetic_samples(camera_order, n: int, size=(640, 360), out_dir=None):
    """SceneSamples over synthetic JPEGs (for calibration readers when no rendered split is at hand)."""
    import tempfile

    from profiling.edge_size import synthetic_samples as samples

    return samples(camera_order, n, out_dir or tempfile.mkdtemp(prefix="drivever-jpegs."), size)


def quantize_dir(onnx_dir, samples, cfg=None, heads: bool = True, n_candidates: int = 16) -> dict:
    """Static INT8 of the encoder (and heads) with `samples`; lists `int8` in the manifest (no accuracy gate)."""
    from profiling.edge_size import int8_for_timing

    return int8_for_timing(onnx_dir, samples, cfg, heads, n_candidates)


def code_hash() -> str:
    h = hashlib.sha256()
    for d in ("models", "export", "calibration", "profiling", "runtime"):
        for p in sorted((ROOT / d).glob("*.py")):
            h.update(p.read_bytes())
    h.update(Path(__file__).read_bytes())
    return h.hexdigest()[:12]


def build(name: str, out_dir, int8: bool = True, log=print) -> Path:
    """Random-weight checkpoint `V.pt` + exported onnx_dir (+ INT8) for profile `name` under out_dir."""
    from export.onnx_export import export_model
    from models.checkpoint import save_checkpoint

    out_dir = Path(out_dir)
    done = out_dir / ".complete"
    if done.is_file():
        return out_dir
    preset, size = profile_spec(name)
    model = random_model(preset, size)
    out_dir.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out_dir / "V.pt", model)
    export_model(model, out_dir, None, check_encoder=name != "paper", log=lambda s: None)
    if int8:
        from runtime.manifest import read_manifest

        samples = synthetic_samples(read_manifest(out_dir).camera_order, 2 if name == "paper" else 4,
                                    out_dir=out_dir / "jpegs")
        quantize_dir(out_dir, samples)
    done.write_text(code_hash())
    log(f"built {name} onnx_dir in {out_dir}")
    return out_dir
