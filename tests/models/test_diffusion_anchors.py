"""Trajectory anchors: k-means deterministic for a seed and independent of KMeans' cluster numbering, headings
from the positions, the anchors file, and the `drivever anchors` stage on a tiny world."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from models.planners.anchors import (ANCHORS_FORMAT, Anchors, anchor_headings, kmeans_anchors, read_anchors,
                                     write_anchors)


def _trajectories(n: int = 90, seed: int = 0) -> np.ndarray:
    """Three families (straight fast, straight slow, a left arc) with noise: (n, 8, 3), headings zero."""
    rng = np.random.default_rng(seed)
    t = np.arange(1, 9) * 0.5
    fams = [np.stack([10 * t, 0 * t], -1), np.stack([3 * t, 0 * t], -1),
            np.stack([8 * np.sin(t / 4) * 4, 4 * 8 * (1 - np.cos(t / 4))], -1)]
    xy = np.stack([fams[i % 3] + rng.normal(0, 0.3, (8, 2)) for i in range(n)])
    return np.concatenate([xy, np.zeros((n, 8, 1))], -1)


def test_kmeans_is_deterministic_for_a_seed_and_canonically_ordered():
    t = _trajectories()
    a = kmeans_anchors(t, 3, seed=0, n_init=4)
    b = kmeans_anchors(t, 3, seed=0, n_init=4)
    np.testing.assert_array_equal(a.anchors, b.anchors)
    np.testing.assert_array_equal(a.counts, b.counts)
    assert a.anchors.shape == (3, 8, 3) and a.anchors.dtype == np.float32 and a.counts.sum() == 90
    np.testing.assert_array_equal(np.sort(a.counts), [30, 30, 30])
    # the centres are the families' means, whatever order the trajectories come in
    c = kmeans_anchors(t[np.random.default_rng(1).permutation(90)], 3, seed=5, n_init=4)
    np.testing.assert_allclose(c.anchors, a.anchors, atol=1e-5)
    # canonical order: the left arc first (largest bearing), then the straight ones by distance
    assert a.anchors[0, -1, 1] > 5 and a.anchors[1, -1, 0] < a.anchors[2, -1, 0]
    assert a.meta["format"] == ANCHORS_FORMAT and a.meta["seed"] == 0 and a.meta["n_init"] == 4


def test_kmeans_refuses_bad_input():
    t = _trajectories(6)
    with pytest.raises(ValueError, match="k must be"):
        kmeans_anchors(t, 7, seed=0, n_init=1)
    with pytest.raises(ValueError, match="trajectories must be"):
        kmeans_anchors(t[:, :4], 2, seed=0, n_init=1)
    bad = t.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        kmeans_anchors(bad, 2, seed=0, n_init=1)


def test_headings_from_position_differences():
    # on a circle with equal steps, the chord p[i+1] - p[i-1] is parallel to the tangent at p[i]
    r, step = 20.0, 0.1
    ang = step * np.arange(1, 9)
    xy = np.stack([r * np.sin(ang), r * (1 - np.cos(ang))], -1)
    h = anchor_headings(xy)
    np.testing.assert_allclose(h[:7], ang[:7], atol=1e-12)
    # the last pose: the direction of p[7] -> p[8], the chord's angle between the two tangents
    np.testing.assert_allclose(h[7], (ang[6] + ang[7]) / 2, atol=1e-12)
    # standing still keeps the previous heading (0 at the start); a reverse motion points backwards
    np.testing.assert_array_equal(anchor_headings(np.zeros((8, 2))), np.zeros(8))
    back = np.stack([-np.arange(1, 9, dtype=float), np.zeros(8)], -1)
    np.testing.assert_allclose(np.abs(anchor_headings(back)), np.pi)


def test_anchors_file_round_trip(tmp_path):
    a = kmeans_anchors(_trajectories(), 3, seed=0, n_init=2)
    p = write_anchors(tmp_path / "a.npz", a, split="navtrain")
    back = read_anchors(p)
    np.testing.assert_array_equal(back.anchors, a.anchors)
    np.testing.assert_array_equal(back.counts, a.counts)
    assert back.meta["split"] == "navtrain" and back.k == 3
    assert write_anchors(tmp_path / "b.npz", a, split="navtrain").read_bytes() == p.read_bytes()
    with pytest.raises(FileNotFoundError, match="drivever anchors"):
        read_anchors(tmp_path / "missing.npz")
    from scenes.atomic import write_npz

    write_npz(tmp_path / "other.npz", {"anchors": a.anchors})
    with pytest.raises(ValueError, match="not an anchors file"):
        read_anchors(tmp_path / "other.npz")
    with pytest.raises(ValueError, match="anchors must be"):
        Anchors(np.zeros((2, 8, 2), np.float32), np.zeros(2, np.int64), {})


def test_anchors_stage_writes_file_and_picture(tiny_world, tmp_path):
    from models.planners.data import load_planner_data
    from stages.anchors import STAGE, AnchorsOptions
    from stages.flags import to_argv

    o = AnchorsOptions(data=Path(tiny_world), out=tmp_path / "anchors.npz", split="mini", k=3, n_init=2,
                       quiet=True)
    s = STAGE.run(o)
    a = read_anchors(s["anchors"])
    humans = load_planner_data(tiny_world, "mini", progress=False).target.numpy()
    np.testing.assert_array_equal(a.anchors, kmeans_anchors(humans, 3, seed=0, n_init=2).anchors)
    assert a.meta["split"] == "mini" and s["scenes"] == len(humans) == a.counts.sum()
    png = Path(s["picture"])
    assert png == tmp_path / "anchors.png" and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert to_argv(o) == ["--data", str(tiny_world), "--out", str(tmp_path / "anchors.npz"), "--split", "mini",
                          "--k", "3", "--n-init", "2", "--quiet"]
