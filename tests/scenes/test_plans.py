"""The plans file: round trip, shapes, names, and the errors a user gets for a bad file."""
import numpy as np
import pytest

from scenes.plans import read_plans, write_plans


def _traj(s=3, n=2):
    return np.random.default_rng(0).normal(size=(s, n, 8, 3))


def test_round_trip_float32_and_names(tmp_path):
    traj = _traj()
    out = write_plans(tmp_path / "p.npz", ["a", "b", "c"], traj, names=["x", "y"])
    p = read_plans(out)
    assert list(p.tokens) == ["a", "b", "c"] and p.trajectories.dtype == np.float32
    assert np.array_equal(p.trajectories, traj.astype(np.float32)) and list(p.names) == ["x", "y"]
    assert set(p.by_token()) == {"a", "b", "c"} and p.by_token()["b"].dtype == np.float64
    per_scene = np.array([["s1", "h"], ["s2", "h"], ["", "h"]])
    assert read_plans(write_plans(tmp_path / "q.npz", ["a", "b", "c"], traj, names=per_scene)).names.shape == (3, 2)


@pytest.mark.parametrize("traj, match", [(np.zeros((3, 2, 8, 2)), r"expected \(S, N, 8, 3\)"),
                                         (np.zeros((2, 2, 8, 3)), r"expected \(S, N, 8, 3\)"),
                                         (np.full((3, 2, 8, 3), np.nan), "finite")])
def test_bad_trajectories_are_refused(tmp_path, traj, match):
    with pytest.raises(ValueError, match=match):
        write_plans(tmp_path / "p.npz", ["a", "b", "c"], traj)
    assert not (tmp_path / "p.npz").exists()


def test_bad_files_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="plans file not found"):
        read_plans(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz"):
        read_plans(tmp_path / "junk.npz")
    np.savez(tmp_path / "half.npz", tokens=np.array(["a"]))
    with pytest.raises(ValueError, match=r"lacks arrays \['trajectories'\]"):
        read_plans(tmp_path / "half.npz")
    with pytest.raises(ValueError, match="names of shape"):
        write_plans(tmp_path / "n.npz", ["a", "b", "c"], _traj(), names=["only-one"])
