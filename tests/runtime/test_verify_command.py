"""`drivever verify` (stages/verify.py) over a tiny generated split."""
from __future__ import annotations

import numpy as np
import pytest

from drivever.cli import main as drivever_main
from scenes.loader import SceneLoader
from scenes.world.generate import generate_split


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("verify_world")
    generate_split(root, "mini", num_logs=1, seed=0, image_size=(160, 90), progress=False)
    return root


@pytest.fixture(scope="module")
def plans(world, tmp_path_factory):
    loader = SceneLoader(world, "mini")
    tokens = np.array(loader.tokens[:5])
    human = np.stack([loader.get_human_trajectory(t).poses for t in tokens])  # (S, 8, 3)
    rng = np.random.default_rng(0)
    traj = human[:, None] + rng.normal(0, 0.5, (len(tokens), 6, 8, 3)) * [1, 1, 0.05]
    path = tmp_path_factory.mktemp("plans") / "plans.npz"
    np.savez(path, tokens=tokens, trajectories=traj.astype(np.float32))
    return path, tokens, traj.astype(np.float32)


def test_verify_writes_refined_plans_and_a_summary(tiny_dir, world, plans, tmp_path, capsys):
    path, tokens, traj = plans
    out = tmp_path / "refined.npz"
    rc = drivever_main(["verify", "--onnx", str(tiny_dir), "--data", str(world), "--split", "mini", "--plans", str(path),
               "--out", str(out), "--threads", "2", "--threshold", "0.5", "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "gated-in rate" in text and "mean confidence" in text and "encoder" in text
    with np.load(out) as z:
        assert list(z["tokens"]) == list(tokens)
        assert z["trajectories"].shape == traj.shape and z["confidence"].shape == traj.shape[:2]
        refined, moved = z["refined"], np.any(z["trajectories"] != traj, axis=(2, 3))
        np.testing.assert_array_equal(refined, moved)
        assert np.all((z["confidence"] > 0.5) == refined)
    # the output is itself a valid plans file for `drivever score`
    from scenes.plans import read_plans

    assert set(read_plans(out).by_token()) == set(tokens)


def test_verify_rejects_bad_plans(tiny_dir, world, tmp_path, capsys):
    def run(plans_path):
        return drivever_main(["verify", "--onnx", str(tiny_dir), "--data", str(world), "--split", "mini", "--plans", str(plans_path),
                     "--out", str(tmp_path / "o.npz"), "--quiet"])

    assert run(tmp_path / "missing.npz") == 2
    assert "plans file not found" in capsys.readouterr().err
    np.savez(tmp_path / "p1.npz", tokens=np.array(["x"]), trajectories=np.zeros((1, 2, 8, 3)))
    assert run(tmp_path / "p1.npz") == 2
    assert "not scenes of split 'mini'" in capsys.readouterr().err
    np.savez(tmp_path / "p2.npz", tokens=np.array(["x"]), trajectories=np.zeros((1, 8, 3)))
    assert run(tmp_path / "p2.npz") == 2
    assert "expected (S, N, 8, 3)" in capsys.readouterr().err
    assert not (tmp_path / "o.npz").exists()
