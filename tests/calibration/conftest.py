"""A tiny rendered world (4 logs, 6 scenes, 64x36 JPEGs, metric caches with PDM-Closed) and a tiny random-weight
onnx_dir."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from _lively import lively_tiny


@pytest.fixture(scope="session")
def world(tmp_path_factory) -> Path:
    from scenes.world.generate import WorldConfig, generate_split
    from scoring.pdm_closed import add_pdm_closed_reference

    root = tmp_path_factory.mktemp("calib_world")
    generate_split(root, "mini", num_logs=4, seed=0, image_size=(64, 36), config=WorldConfig.tiny(),
                   finalize_cache=add_pdm_closed_reference, progress=False)
    return root


@pytest.fixture(scope="session")
def tiny_fp32(tmp_path_factory) -> Path:
    """Checkpoint -> export.onnx_export.export_onnx (FP32 only); copy it before adding INT8."""
    from export.onnx_export import export_onnx
    from models.checkpoint import save_checkpoint

    root = tmp_path_factory.mktemp("calib_tiny")
    save_checkpoint(root / "V.pt", lively_tiny())
    export_onnx(root / "V.pt", root / "onnx", "tiny", log=lambda s: None)
    return root / "onnx"


@pytest.fixture
def onnx_dir(tiny_fp32, tmp_path) -> Path:
    out = tmp_path / "onnx"
    shutil.copytree(tiny_fp32, out)
    return out


@pytest.fixture(scope="session")
def calibrated(tiny_fp32, world, tmp_path_factory):
    """One `drivever calibrate --out` run on the tiny profile: a calibrated copy of `tiny_fp32` (shared by the
    tests that only read its results)."""
    from stages.calibrate import CalibrateOptions, run

    out = tmp_path_factory.mktemp("calibrated") / "onnx"
    report = run(CalibrateOptions(onnx=tiny_fp32, out=out, data=world, split="mini", samples=3, eval_samples=3,
                                  candidates=8, log=lambda s: None))
    return out, report
