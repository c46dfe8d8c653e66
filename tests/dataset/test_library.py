"""Primitive library: clustering by command and state, condition-respecting retrieval, widening, file round trip."""
import numpy as np
import pytest

from dataset.config import DatasetConfig
from dataset.library import PrimitiveLibrary, build_library, ego_state_features


def _scenes(n=240, seed=0):
    rng = np.random.default_rng(seed)
    cmd = rng.integers(0, 3, n)
    speed = rng.uniform(0, 15, n)
    accel = rng.normal(0, 1, n)
    t = 0.5 * np.arange(1, 9)
    traj = np.zeros((n, 8, 3), np.float32)
    traj[:, :, 0] = speed[:, None] * t
    traj[:, :, 1] = (cmd[:, None] - 1.0) * -0.1 * t ** 2 + rng.normal(0, 0.1, (n, 1))
    tokens = [f"tok{i:04d}" for i in range(n)]
    return tokens, [f"log{i // 20}" for i in range(n)], cmd, np.stack([speed, accel], 1), traj


CFG = DatasetConfig(n_candidates=16, n_half=4, state_clusters=4, seed=1)


@pytest.fixture(scope="module")
def lib():
    return build_library(*_scenes(), CFG, split="train")


def test_clusters_are_per_command(lib):
    assert lib.num_clusters == 12  # 3 commands present x 4
    for k in range(lib.num_clusters):
        assert set(lib.commands[lib.members(k)].tolist()) == {lib.cluster_command[k]}
    assert lib.cluster_scenes.sum() == 240 == len(lib)


def test_assignment_is_nearest_centre_of_the_command(lib):
    rng = np.random.default_rng(5)
    for _ in range(50):
        c, s, a = int(rng.integers(0, 3)), rng.uniform(0, 15), rng.normal()
        k = lib.assign(c, s, a)
        assert lib.cluster_command[k] == c
        z = lib.standardise([s, a])
        same = np.flatnonzero(lib.cluster_command == c)
        assert k == same[np.argmin(np.linalg.norm(lib.centres[same] - z, axis=1))]


def test_retrieval_respects_conditioning_and_excludes_self(lib):
    tokens, _, cmd, states, _ = _scenes()
    for i in range(0, 240, 7):
        rng = np.random.default_rng(i)
        k = lib.assign(cmd[i], *states[i])
        avail = lib.members(k)
        avail = avail[lib.tokens[avail] != tokens[i]]
        n = min(10, len(avail))
        r = lib.retrieve(cmd[i], *states[i], n, tokens[i], rng)
        assert len(r.indices) == n and len(set(r.indices.tolist())) == n
        assert r.cluster == k and r.clusters_used == 1 and not r.crossed_command
        assert np.all(lib.cluster[r.indices] == k)  # the scene's own state cluster
        assert np.all(lib.commands[r.indices] == cmd[i])  # ... so its own command
        assert tokens[i] not in lib.tokens[r.indices]


def test_widening_takes_nearest_same_command_clusters_first(lib):
    c, s, a = 1, 7.0, 0.0
    k0 = lib.assign(c, s, a)
    same = np.flatnonzero(lib.cluster_command == c)
    n_same = sum(len(lib.members(k)) for k in same)
    # more than the own cluster, fewer than the whole command: stays within the command
    n = len(lib.members(k0)) + 1
    r = lib.retrieve(c, s, a, n, None, np.random.default_rng(0))
    assert r.clusters_used == 2 and not r.crossed_command
    order = lib.widening_order(k0)
    assert order[0] == k0 and lib.cluster_command[order[1]] == c
    d = np.linalg.norm(lib.centres[same] - lib.centres[k0], axis=1)
    assert order[1] == same[np.argsort(d, kind="stable")[1]]  # the nearest other centre of the command
    assert set(lib.cluster[r.indices].tolist()) == {k0, order[1]}
    assert np.all(lib.cluster[r.indices][: len(lib.members(k0))] == k0)  # the own cluster is taken whole
    # more than the command holds: crosses into other commands
    r = lib.retrieve(c, s, a, n_same + 5, None, np.random.default_rng(0))
    assert r.crossed_command and len(r.indices) == n_same + 5
    assert np.sum(lib.commands[r.indices] == c) == n_same
    # more than the library holds: everything but the excluded token
    r = lib.retrieve(c, s, a, 10_000, lib.tokens[0], np.random.default_rng(0))
    assert len(r.indices) == len(lib) - 1 and 0 not in r.indices


def test_missing_command_falls_back_to_all_clusters(lib):
    k = lib.assign(3, 5.0, 0.0)  # no "unknown" scenes in the library
    assert lib.cluster_command[k] in (0, 1, 2)


def test_retrieval_is_reproducible(lib):
    a = lib.retrieve(0, 5.0, 0.2, 8, None, np.random.default_rng(42)).indices
    b = lib.retrieve(0, 5.0, 0.2, 8, None, np.random.default_rng(42)).indices
    np.testing.assert_array_equal(a, b)


def test_build_is_deterministic_and_round_trips(lib, tmp_path):
    again = build_library(*_scenes(), CFG, split="train")
    assert again.version == lib.version
    p = lib.save(tmp_path / "lib.npz")
    back = PrimitiveLibrary.load(p)
    assert back.version == lib.version and back.config == lib.config
    np.testing.assert_array_equal(back.trajectories, lib.trajectories)
    np.testing.assert_array_equal(back.tokens, lib.tokens)


def test_tampered_library_is_rejected(lib, tmp_path):
    from scenes.atomic import read_npz, write_npz

    a, meta = read_npz(lib.save(tmp_path / "lib.npz"))
    a["trajectories"] = a["trajectories"] + 1
    write_npz(tmp_path / "bad.npz", a, meta)
    with pytest.raises(ValueError, match="corrupt"):
        PrimitiveLibrary.load(tmp_path / "bad.npz")
    with pytest.raises(FileNotFoundError):
        PrimitiveLibrary.load(tmp_path / "none.npz")


def test_second_kmeans_keeps_real_trajectories(lib):
    cfg = DatasetConfig(n_candidates=16, n_half=4, state_clusters=4, primitives_per_cluster=5, seed=1)
    tokens, logs, cmd, states, traj = _scenes()
    red = build_library(tokens, logs, cmd, states, traj, cfg)
    assert red.num_clusters == lib.num_clusters and len(red) <= 5 * red.num_clusters
    for k in range(red.num_clusters):
        assert 1 <= len(red.members(k)) <= 5
    index = {t: i for i, t in enumerate(tokens)}
    for t, tr, c in zip(red.tokens, red.trajectories, red.commands):  # medoids: unchanged human trajectories
        np.testing.assert_array_equal(tr, traj[index[str(t)]])
        assert c == cmd[index[str(t)]]


def test_bad_inputs_are_named():
    tokens, logs, cmd, states, traj = _scenes(10)
    with pytest.raises(ValueError, match="commands"):
        build_library(tokens, logs, np.full(10, 7), states, traj, CFG)
    with pytest.raises(ValueError, match="unique"):
        build_library(["a"] * 10, logs, cmd, states, traj, CFG)
    with pytest.raises(ValueError, match="zero scenes"):
        build_library([], [], [], np.zeros((0, 2)), np.zeros((0, 8, 3)), CFG)
    lib = build_library(tokens, logs, cmd, states, traj, CFG)
    with pytest.raises(ValueError, match="command"):
        lib.assign(4, 1.0, 0.0)


def test_state_features():
    f = ego_state_features([[3.0, 4.0]], [[-1.5, 0.2]])
    np.testing.assert_allclose(f, [[5.0, -1.5]])


def test_exclude_same_log(lib):
    tokens, logs, cmd, states, _ = _scenes()
    r = lib.retrieve(cmd[0], *states[0], 200, tokens[0], np.random.default_rng(0), exclude_log=logs[0])
    assert logs[0] not in set(lib.log_names[r.indices].tolist())
    assert len(r.indices) == 200 - 0 and len(set(r.indices.tolist())) == 200
