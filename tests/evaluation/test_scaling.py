"""Test-time scaling helpers: candidate variants, iterative refinement and best-of-N on a stand-in verifier."""
from types import SimpleNamespace

import numpy as np
import pytest

from dataset.perturb import bend, retime
from evaluation.scaling import VARIANT_GRID, best_of_n, candidate_variants, iterative_refine


def straight(speed=8.0):
    t = 0.5 * np.arange(1, 9)
    return np.stack([speed * t, np.zeros(8), np.zeros(8)], -1)


def test_retime_and_bend():
    tau = straight()
    np.testing.assert_allclose(retime(tau, 1.0), tau, atol=1e-12)
    np.testing.assert_allclose(retime(tau, 0.5)[:, 0], 0.5 * tau[:, 0], atol=1e-12)
    np.testing.assert_allclose(retime(tau, 1.5)[-1], [48.0, 0.0, 0.0], atol=1e-9)  # extrapolated straight on
    np.testing.assert_allclose(retime(tau, 0.0), np.zeros((8, 3)), atol=1e-12)  # a stop
    np.testing.assert_allclose(bend(tau, 0.0), tau)
    b = bend(tau, 1.0)
    assert b[-1, 1] == pytest.approx(1.0) and b[0, 1] == pytest.approx(1.0 / 64)
    assert np.all(b[:, 2] > 0) and np.all(np.abs(b[:, 2]) < 0.2)  # turning left, gently
    still = np.zeros((8, 3))
    np.testing.assert_allclose(retime(still, 1.25), still)


def test_candidate_variants():
    tau = straight()
    c = candidate_variants(tau, 8)
    assert c.shape == (8, 8, 3) and c.dtype == np.float32
    np.testing.assert_allclose(c[0], tau, atol=1e-6)
    assert len({c[i].tobytes() for i in range(8)}) == 8
    with pytest.raises(ValueError):
        candidate_variants(tau, len(VARIANT_GRID) + 1)


class Stub:
    """p = x of the last pose / 100; refinement moves every x by -10 m (a trajectory 'too fast')."""

    threshold = 0.3

    def confidence(self, tokens, ego, cmd, traj):
        return np.asarray(traj)[:, -1, 0] / 100.0

    def refine(self, images, ego, cmd, traj, scene_tokens=None):
        traj = np.asarray(traj, np.float32)
        p = float(traj[-1, 0] / 100.0)
        gated = p > self.threshold
        out = traj.copy()
        if gated:
            out[:, 0] -= 10.0
        return SimpleNamespace(trajectory=out, confidence=np.float32(p), refined=np.bool_(gated),
                               timings={"confidence": 0.1, "refinement": 0.2 if gated else 0.0})


def test_iterative_refine_stops_when_the_gate_closes():
    tau = straight(12.0)  # last x 48 m: p 0.48 -> 38 (0.38) -> 28 (0.28, closed)
    r = iterative_refine(Stub(), None, None, 1, tau, max_steps=4)
    assert r["steps"] == 2
    np.testing.assert_allclose(r["trajectories"][:, -1, 0], [38, 28, 28, 28])
    np.testing.assert_allclose(r["confidence"][:3], [0.48, 0.38, 0.28], rtol=1e-5)
    assert np.isnan(r["confidence"][3])
    np.testing.assert_allclose(r["ms_cumulative"], [0.3, 0.6, 0.7, 0.7])
    with pytest.raises(ValueError):
        iterative_refine(Stub(), None, None, 1, tau, max_steps=0)


def test_best_of_n_keeps_the_most_confident():
    cands = np.stack([straight(12.0), straight(4.0), straight(8.0)]).astype(np.float32)
    r = best_of_n(Stub(), None, None, 1, cands)
    assert r["index"] == 1 and not r["gated"]  # p = 0.16 <= 0.3: passes unchanged
    np.testing.assert_allclose(r["refined"], cands[1])
    np.testing.assert_allclose(r["confidence"], [0.48, 0.16, 0.32], rtol=1e-6)


def test_perturbed_humans_are_retimed_and_bent_copies():
    from dataset.perturb import perturbed_humans

    tau = np.stack([np.arange(1, 9) * 4.0, np.zeros(8), np.zeros(8)], axis=1)  # 8 m/s straight ahead
    p = perturbed_humans(tau, 50, np.random.default_rng(0))
    assert p.shape == (50, 8, 3) and p.dtype == np.float32
    # speed x [0.5, 1.5]: the last pose lies 16..48 m ahead; the bend is at most 2 m at 4 s
    assert np.all((p[:, -1, 0] > 16.0 - 1.0) & (p[:, -1, 0] < 48.0 + 1e-3))
    assert np.all(np.abs(p[:, -1, 1]) <= 2.0 + 1e-6) and np.abs(p[:, -1, 1]).max() > 1.0
    again = perturbed_humans(tau, 50, np.random.default_rng(0))
    np.testing.assert_array_equal(p, again)
    assert perturbed_humans(tau, 0, np.random.default_rng(0)).shape == (0, 8, 3)
    with pytest.raises(ValueError, match="max_speed_change"):
        perturbed_humans(tau, 3, np.random.default_rng(0), max_speed_change=2.0)
