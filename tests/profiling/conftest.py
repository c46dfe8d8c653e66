"""A tiny random-weight DriveVer: its checkpoint, its FP32 onnx_dir, and a calibrated copy with INT8 graphs."""
from __future__ import annotations

from pathlib import Path

import pytest


def _lively_tiny():
    """The tiny preset with random weights that make the scene tokens depend on the images."""
    import torch

    from models.config import tiny
    from models.verifier import DriveVer, liven_random_weights

    torch.manual_seed(0)
    return liven_random_weights(DriveVer(tiny()).eval())


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    from models.checkpoint import save_checkpoint

    path = tmp_path_factory.mktemp("profile_tiny") / "V.pt"
    save_checkpoint(path, _lively_tiny())
    return path


@pytest.fixture(scope="session")
def tiny_fp32(tiny_checkpoint) -> Path:
    """export.onnx_export.export_onnx of the checkpoint (FP32 only)."""
    from export.onnx_export import export_onnx

    out = tiny_checkpoint.parent / "onnx"
    export_onnx(tiny_checkpoint, out, "tiny", log=lambda s: None)
    return out


@pytest.fixture(scope="session")
def tiny_int8(tiny_fp32, tmp_path_factory) -> Path:
    """`drivever calibrate --out` of `tiny_fp32` on a tiny rendered world: the FP32 and INT8 graphs."""
    from scenes.world.generate import WorldConfig, generate_split
    from scoring.pdm_closed import add_pdm_closed_reference
    from stages.calibrate import CalibrateOptions, run

    root = tmp_path_factory.mktemp("profile_int8")
    generate_split(root / "data", "mini", num_logs=4, seed=0, image_size=(64, 36), config=WorldConfig.tiny(),
                   finalize_cache=add_pdm_closed_reference, progress=False)
    report = run(CalibrateOptions(onnx=tiny_fp32, out=root / "onnx", data=root / "data", split="mini", samples=3,
                                  eval_samples=3, candidates=8, log=lambda s: None))
    assert report["accepted"], report["tried"]
    return root / "onnx"
