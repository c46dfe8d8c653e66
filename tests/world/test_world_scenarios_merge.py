"""Merge: the ego's lane ends in a lane drop and it merges in behind a car in the lane beside (issue 16).

The scenario: constant velocity drives straight on where the lane ends and fails (PDMS < 0.8) in several scenes,
the human merges and passes every scene."""
from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from scenes.world.layouts import build_layout
from scenes.world.scenarios import DESCRIPTIONS, SCENARIOS, setup_episode
from scenes.world.traffic import LaneFollower, make_snapshot

from scoring.episode_scores import episode_scores


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lane_drop_tapers_the_outer_lane_into_the_one_beside(seed):
    layout = build_layout("lane_drop", "drop", np.random.default_rng(seed))
    m, road = layout.map, layout.roads[0]
    counts = [len(m.roadblock(b).lane_ids) for b in road.fwd_blocks]
    k = next(i for i in range(len(counts) - 1) if counts[i + 1] < counts[i])
    assert counts[k + 1] == counts[k] - 1 and set(counts[:k + 1]) == {counts[0]} and set(counts[k + 1:]) == {
        counts[0] - 1}
    assert all(len(m.roadblock(b).lane_ids) == road.n_bwd for b in road.bwd_blocks)  # the other way is unchanged
    taper = m.lane(m.roadblock(road.fwd_blocks[k]).lane_ids[-1])
    beside = m.lane(m.roadblock(road.fwd_blocks[k]).lane_ids[-2])
    (nxt,) = taper.successors
    assert beside.successors == (nxt,) or list(beside.successors) == [nxt]
    assert sorted(m.lane(nxt).predecessors) == sorted([taper.id, beside.id])
    # the taper starts one lane width outside the lane beside and ends on its centre line, heading continuous
    w = taper.width
    assert np.linalg.norm(taper.baseline[0, :2] - beside.baseline[0, :2]) == pytest.approx(w, abs=0.02)
    assert np.linalg.norm(taper.baseline[-1, :2] - beside.baseline[-1, :2]) < 0.02
    assert abs(taper.baseline[-1, 2] - m.lane(nxt).baseline[0, 2]) < 0.01
    # the drivable area narrows with it: the outer lane's straight extension lies off the road after the taper
    after = Polygon(m.roadblock(road.fwd_blocks[k + 1]).polygon)
    before = m.lane(m.roadblock(road.fwd_blocks[k - 1]).lane_ids[-1])
    x, y, h = before.baseline[-1]
    ahead = np.array([x, y]) + (taper.length + 10.0) * np.array([np.cos(h), np.sin(h)])
    assert not after.buffer(0.5).contains(Point(ahead))
    assert after.contains(Point(m.lane(nxt).baseline[10, :2]))


def test_the_human_yields_to_the_car_in_the_lane_it_merges_into():
    setup = setup_episode("merge", None, np.random.default_rng(4), "merge-test", ("k",), 15.0, 2.0, 0.0, 0.0, {})
    ego = setup.ego
    (partner,) = [a for a in setup.actors if isinstance(a, LaneFollower)]
    me = ego.as_actor()
    snap = make_snapshot([partner, me])
    gap, v, who = ego._merge_leader(snap, np.array([0]), ego.s + ego.params.front_length, 200.0)
    assert who == 0 and np.isfinite(gap) and v == pytest.approx(partner.v, rel=1e-6)
    # the same car one lane further out (not in the lane merged into) is no merge partner
    far = LaneFollower("x", "vehicle", partner.length, partner.width, 1.6, (0, 0, 0), path=partner.path,
                       s=partner.s, v=partner.v, lateral=4.0 * setup.layout.map.lane(partner.path.lane_ids[0]).width)
    far.place()
    assert ego._merge_leader(make_snapshot([far, me]), np.array([0]), ego.s + 4.0, 200.0)[2] == -1


@pytest.mark.parametrize("index", [3, 6])
def test_constant_velocity_fails_and_the_human_passes(tmp_path, index):
    assert "merge" in SCENARIOS and DESCRIPTIONS["merge"]
    stats, human, cv = episode_scores(tmp_path, "navtest", 123, index, scenario="merge")
    assert stats["scenario"] == "merge" and stats["notes"]["event"] == "merge" and stats["layout"] == "lane_drop"
    assert stats["collisions"] == 0 and stats["lane_changes"] == 0  # the taper is the lane change
    assert (human >= 0.8).all(), f"human PDMS {np.round(human, 2)}"
    assert (cv < 0.8).sum() >= 3, f"constant velocity PDMS {np.round(cv, 2)}"
