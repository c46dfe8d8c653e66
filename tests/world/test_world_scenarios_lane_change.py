"""Cut-out and cut-in: traffic lane changes that the ego history cannot foretell (issue 16).

Each scenario: constant velocity fails some of its scenes (PDMS < 0.8) and the human passes every scene."""
from __future__ import annotations

import numpy as np
import pytest

from scenes.world.layouts import build_layout
from scenes.world.lane_path import LanePath
from scenes.world.scenarios import DESCRIPTIONS, SCENARIOS, _chain
from scenes.world.traffic import DT_S, Actor, LaneChange, LaneFollower, make_snapshot

from scoring.episode_scores import episode_scores


def test_traffic_lane_change_is_smooth_and_ends_in_the_target_lane():
    layout = build_layout("straight", "lc-test", np.random.default_rng(0), min_fwd_lanes=2)
    m, road = layout.map, layout.roads[0]
    assert all(len(m.roadblock(b).lane_ids) >= 2 for b in road.fwd_blocks)
    a, b = LanePath(m, _chain(m, road.fwd_blocks, 0)), LanePath(m, _chain(m, road.fwd_blocks, 1))
    width = m.lane(b.lane_ids[0]).width
    car = LaneFollower("t", "vehicle", 4.5, 1.9, 1.6, (0, 0, 0), path=a, s=20.0, v=10.0)
    car.params.v0_factor = 10.0 / (a.speed_limit_at(20.0) or 13.0)
    car.lane_change = LaneChange(target=b, offset=-width, start_time_s=0.5, duration_s=2.5)
    car.place()
    xy = [(car.x, car.y)]
    for k in range(60):
        snap = make_snapshot([car])
        car.decide(k * DT_S, snap, 0, {})
        car.step(k * DT_S, DT_S)
        xy.append((car.x, car.y))
    assert car.lane_change is None and car.path is b  # finished, now following the target lanes
    assert abs(car.lateral) < 0.05
    steps = np.linalg.norm(np.diff(np.array(xy), axis=0), axis=1)
    assert steps.max() < 10.0 * DT_S * 1.05  # no jump when the path switches
    _, lat = b.line.project(np.array(xy[-1:]))
    assert abs(lat[0]) < 0.05


def test_lane_change_starts_when_the_ego_comes_within_its_gap():
    """The gap trigger: the ego (the snapshot's last box) behind in the next lane, front to the car's rear."""
    layout = build_layout("straight", "lc-gap", np.random.default_rng(0), min_fwd_lanes=2)
    m, road = layout.map, layout.roads[0]
    a, b = LanePath(m, _chain(m, road.fwd_blocks, 0)), LanePath(m, _chain(m, road.fwd_blocks, 1))
    width = m.lane(a.lane_ids[0]).width

    def started(ego_gap: float | None) -> bool:
        car = LaneFollower("t", "vehicle", 4.6, 1.9, 1.6, (0, 0, 0), path=b, s=60.0, v=6.0)
        car.lane_change = LaneChange(target=a, offset=width, start_gap_m=20.0)
        car.place()
        boxes = [car]
        if ego_gap is not None:  # ego box centre on lane a, its front `ego_gap` behind the car's rear
            x, y, h = a.line.interpolate(60.0 - 2.3 - ego_gap - 2.5)
            boxes.append(Actor("ego", "vehicle", 5.0, 2.0, 1.8, (0, 0, 0), x, y, h, 12.0 * np.cos(h), 12.0 * np.sin(h)))
        car.decide(0.0, make_snapshot(boxes), 0, {})
        return car.lane_change.s0 is not None

    assert not started(None)  # no ego: only the (unset) time and distance triggers
    assert not started(21.0)
    assert started(19.0)
    assert not started(-30.0)  # an ego far ahead of the car is not behind it


@pytest.mark.parametrize("scenario, index", [("cut_out", 0), ("cut_out", 1), ("cut_in", 0), ("cut_in", 1),
                                             ("cut_in", 2), ("cut_in", 5)])
def test_constant_velocity_fails_and_the_human_passes(tmp_path, scenario, index):
    assert scenario in SCENARIOS and DESCRIPTIONS[scenario]
    stats, human, cv = episode_scores(tmp_path, "navtest", 123, index, scenario=scenario)
    assert stats["scenario"] == scenario and stats["notes"]["event"] == scenario and stats["collisions"] == 0
    assert (human >= 0.8).all(), f"human PDMS {np.round(human, 2)}"
    assert (cv < 0.8).sum() >= 3, f"constant velocity PDMS {np.round(cv, 2)}"
