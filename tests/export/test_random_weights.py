"""`python export/to_onnx.py --random-weights --profile P --out DIR`: a complete onnx_dir before any training,
marked untrained in the manifest; the Verifier warns once per onnx_dir when it loads one."""
from __future__ import annotations

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch

import drivever_onnx_fixture as fx
from export.onnx_export import random_weights_model
from runtime import UntrainedModelWarning, Verifier


@pytest.fixture(scope="module")
def random_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("random") / "onnx"
    proc = subprocess.run([sys.executable, str(fx.REPO / "export" / "to_onnx.py"), "--random-weights",
                           "--profile", "tiny", "--seed", "3", "--out", str(out)],
                          capture_output=True, text=True, cwd=fx.REPO)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "untrained" in proc.stdout
    return out


def test_random_weights_export_is_complete_and_flagged(random_dir):
    m = json.loads((random_dir / "manifest.json").read_text())
    assert m["trained"] is False and m["profile"] == "tiny"
    assert m["source_checkpoint"] == {"random_weights": True, "seed": 3}
    assert m["export_check"]["encoder_checked"] and max(m["export_check"]["max_abs_diff"].values()) <= 1e-4
    with pytest.warns(UntrainedModelWarning, match="random weights \\(seed 3\\).*latency profiling only"):
        v = Verifier(random_dir)
    assert v.trained is False
    with warnings.catch_warnings():
        warnings.simplefilter("error", UntrainedModelWarning)  # once per onnx_dir and process
        Verifier(random_dir, threads=1)
    imgs = {c: np.full((180, 320, 3), 60 + 40 * i, np.uint8) for i, c in enumerate(v.camera_order)}
    traj = np.cumsum(np.tile([[1.5, 0.0, 0.0]], (8, 1)), axis=0).astype(np.float32)
    r = v.refine(imgs, np.zeros(4), 1, traj)
    assert r.trajectory.shape == (8, 3) and np.isfinite(r.confidence)


def test_trained_exports_do_not_warn(tiny_dir):
    with warnings.catch_warnings():
        warnings.simplefilter("error", UntrainedModelWarning)
        assert Verifier(tiny_dir).trained is True


def test_random_weights_are_seeded():
    a, b, c = (random_weights_model("tiny", s).state_dict() for s in (5, 5, 6))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)
    with pytest.raises(ValueError, match="unknown profile 'huge'"):
        random_weights_model("huge")
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        random_weights_model("tiny", -1)
