"""Verifier's public per-call gate options (threshold=, alpha=), `direction()`, `encode(array)`, and the light
imports of `runtime.contract` / `runtime.manifest`."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from runtime import Verifier
from runtime.contract import wrap_heading

REPO = Path(__file__).resolve().parents[2]
STATUS = np.array([6.0, 0.1, 0.3, -0.05])


def candidates(n: int, seed: int = 0) -> np.ndarray:
    """(n, 8, 3) float32: speeds 2-12 m/s, yaw rates -0.3..0.3 rad/s, seeded."""
    rng = np.random.default_rng(seed)
    t = 0.5 * np.arange(1, 9)
    v = rng.uniform(2, 12, (n, 1))
    yaw = rng.uniform(-0.3, 0.3, (n, 1))
    return np.stack([v * t, 0.5 * v * yaw * t ** 2, yaw * t], -1).astype(np.float32)


@pytest.fixture(scope="module")
def v(tiny_dir):
    return Verifier(tiny_dir, threads=1)


@pytest.fixture(scope="module")
def tokens(v, images):
    return v.encode(images)


def _same(a, b):
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    np.testing.assert_array_equal(a.confidence, b.confidence)
    assert a.status == b.status and a.threshold == b.threshold and a.alpha == b.alpha


@pytest.mark.parametrize("threshold, alpha", [(0.0, 0.25), (0.5, 0.5), (1.0, 2.0)])
def test_per_call_options_equal_a_verifier_built_with_them(tiny_dir, v, tokens, threshold, alpha):
    traj = candidates(9)
    other = Verifier(tiny_dir, threads=1, threshold=threshold, alpha=alpha)
    _same(v.refine(None, STATUS, 1, traj, scene_tokens=tokens, threshold=threshold, alpha=alpha),
          other.refine(None, STATUS, 1, traj, scene_tokens=tokens))


def test_per_call_options_do_not_stick(v, tokens):
    traj = candidates(6)
    before = v.refine(None, STATUS, 1, traj, scene_tokens=tokens)
    opened = v.refine(None, STATUS, 1, traj, scene_tokens=tokens, threshold=0.0, alpha=3.0)
    assert opened.threshold == 0.0 and opened.alpha == 3.0 and opened.refined.all()
    after = v.refine(None, STATUS, 1, traj, scene_tokens=tokens)
    _same(before, after)
    assert after.threshold == v.threshold == v.manifest.threshold and after.alpha == v.alpha


def test_the_gate_is_p_greater_than_the_call_threshold(v, tokens):
    traj = candidates(16)
    p = v.confidence(tokens, STATUS, 1, traj)
    for th in (0.0, float(np.median(p)), 1.0):
        r = v.refine(None, STATUS, 1, traj, scene_tokens=tokens, threshold=th)
        np.testing.assert_array_equal(r.gated_in, p > th)


def test_direction_is_the_refinement_step(v, tokens):
    traj = candidates(5)
    u = v.direction(tokens, STATUS, 1, traj)
    assert u.shape == traj.shape and u.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(u.reshape(5, -1), axis=1), 1.0, atol=1e-5)  # "direction": unit u
    for alpha in (0.3, 1.7):
        r = v.refine(None, STATUS, 1, traj, scene_tokens=tokens, threshold=0.0, alpha=alpha)
        want = traj + np.float32(alpha) * u
        want[..., 2] = wrap_heading(want[..., 2])
        np.testing.assert_allclose(r.trajectory, want, atol=1e-6)
    np.testing.assert_array_equal(v.direction(tokens, STATUS, 1, traj[0]), v.direction(tokens, STATUS, 1, traj[:1]))
    assert v.direction(tokens, STATUS, 1, traj[0]).shape == (1, 8, 3)  # as confidence: the N axis is kept


@pytest.mark.parametrize("kw, match", [
    ({"threshold": 1.5}, r"threshold must be a number in \[0, 1\], got 1.5"),
    ({"threshold": -0.1}, r"threshold must be a number in \[0, 1\]"),
    ({"threshold": True}, "threshold must be"),
    ({"threshold": "0.5"}, "threshold must be"),
    ({"alpha": -1.0}, r"alpha must be a finite number >= 0, got -1.0"),
    ({"alpha": float("inf")}, "alpha must be"),
    ({"alpha": float("nan")}, "alpha must be"),
])
def test_bad_per_call_options_raise(v, tokens, kw, match):
    with pytest.raises(ValueError, match=match):
        v.refine(None, STATUS, 1, candidates(2), scene_tokens=tokens, **kw)


def test_encode_takes_the_preprocessed_array(v, images, tokens):
    x = v.preprocess(images)
    np.testing.assert_array_equal(v.encode(x), tokens)
    with pytest.raises(ValueError, match=r"images has shape \(3, 3, .*expected \(4, 3, "):
        v.encode(x[:3])
    with pytest.raises(ValueError, match="images has dtype uint8"):
        v.encode(x.astype(np.uint8))


def test_nothing_outside_runtime_touches_verifier_private_members():
    private = ("_sessions", "_out", "_encode", "_run_head", "_head_inputs", "_check_tokens", "_check_status",
               "_check_command", "_check_trajectory", "_check_preprocessed")
    pattern = re.compile(r"(?<!\bself)\.(" + "|".join(private) + r")\b")  # on another object
    hits = []
    for folder in ("calibration", "perf", "export", "evaluation", "models", "dataset", "drivever", "browser"):
        for f in sorted((REPO / folder).rglob("*.py")):
            for i, line in enumerate(f.read_text().splitlines(), 1):
                if pattern.search(line):
                    hits.append(f"{f.relative_to(REPO)}:{i}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_contract_and_manifest_import_without_onnxruntime_or_cv2():
    code = ("import json, sys\nimport runtime.contract, runtime.manifest\n"
            "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in ('onnxruntime', 'cv2'))))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1]) == []
