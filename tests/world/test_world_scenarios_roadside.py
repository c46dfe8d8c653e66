"""Pedestrian stepping out from between parked cars, and a lane closed by cones (issue 16).

Each scenario: constant velocity fails some of its scenes (PDMS < 0.8) and the human passes every scene."""
from __future__ import annotations

import numpy as np
import pytest

from scenes.world.lane_path import LanePath
from scenes.world.scenarios import CONE_LINE_INSET_M, DESCRIPTIONS, PARKED_ROW_GAP_M, SCENARIOS, setup_episode
from scenes.world.traffic import Walker

from scoring.episode_scores import episode_scores


def test_parked_row_lies_outside_the_ego_lane_with_the_walker_in_a_gap():
    setup = setup_episode("pedestrian_between_parked", None, np.random.default_rng(5), "pbp-test", ("k",), 15.0,
                          2.0, 1.0, 1.0, {})
    path: LanePath = setup.ego.path
    walkers = [a for a in setup.actors if isinstance(a, Walker) and a.trigger is not None]
    assert len(walkers) == 1 and np.isinf(walkers[0].start_s)  # waits until the ego comes close
    row = [a for a in setup.actors if a.parked and a.kind == "vehicle"]
    assert len(row) >= 4
    half_lane = 0.5 * setup.layout.map.lane(path.lane_at(setup.ego.s)).width
    s, lat = path.line.project(np.array([[a.x, a.y] for a in row]))
    inner = -lat - np.array([a.width for a in row]) / 2  # inner side of each car, right of the lane centre
    assert (inner >= half_lane + PARKED_ROW_GAP_M - 0.05).all(), inner - half_lane
    sw, _ = path.line.project(np.array([[walkers[0].x, walkers[0].y]]))
    lo = s[s < sw[0]].max() + 2.1 if (s < sw[0]).any() else -np.inf  # nearest car ends (<= 5.2 m long)
    hi = s[s > sw[0]].min() - 2.1 if (s > sw[0]).any() else np.inf
    assert lo < sw[0] < hi and (s < sw[0]).any() and (s > sw[0]).any()


@pytest.mark.parametrize("scenario, index", [("pedestrian_between_parked", 2), ("pedestrian_between_parked", 3)])
def test_constant_velocity_fails_and_the_human_passes(tmp_path, scenario, index):
    assert scenario in SCENARIOS and DESCRIPTIONS[scenario]
    stats, human, cv = episode_scores(tmp_path, "navtest", 123, index, scenario=scenario)
    assert stats["scenario"] == scenario and stats["collisions"] == 0
    assert (human >= 0.8).all(), f"human PDMS {np.round(human, 2)}"
    assert (cv < 0.8).sum() >= 3, f"constant velocity PDMS {np.round(cv, 2)}"


@pytest.mark.parametrize("index", [1, 5, 18])  # 5 and 18: the human lost its TTC (NC) to the cone line once
def test_construction_is_the_cone_closed_lane_and_the_human_changes_lane(tmp_path, index):
    """`construction` is the "lane closed by cones ahead" scenario (no separate cones_lane_closed label)."""
    assert "cones" in DESCRIPTIONS["construction"]
    stats, human, cv = episode_scores(tmp_path, "navtest", 123, index, scenario="construction")
    assert stats["notes"]["blocker"] == "construction" and stats["lane_changes"] == 1 and stats["collisions"] == 0
    assert (human >= 0.8).all(), f"human PDMS {np.round(human, 2)}"
    assert (cv < 0.8).sum() >= 3, f"constant velocity PDMS {np.round(cv, 2)}"


def test_amber_then_red_with_cross_traffic(tmp_path):
    """The light turns amber then red in the log; running it (constant velocity) meets the cross platoon."""
    assert "amber_red_cross" in SCENARIOS and DESCRIPTIONS["amber_red_cross"]
    stats, human, cv = episode_scores(tmp_path, "navtest", 123, 3, scenario="amber_red_cross")
    assert stats["notes"]["event"] == "amber_red_cross" and stats["collisions"] == 0
    assert (human >= 0.8).all(), f"human PDMS {np.round(human, 2)}"
    assert (cv < 0.8).sum() >= 3, f"constant velocity PDMS {np.round(cv, 2)}"


def test_construction_cone_line_stands_inside_the_closed_lane():
    """The cones along the closed lane stand CONE_LINE_INSET_M inside its edge towards the open lane, where the
    taper ends; the taper starts at the other edge."""
    setup = None
    for seed in range(20):  # a set-up whose blocker is the construction site
        setup = setup_episode("construction", None, np.random.default_rng(seed), "cons-test", ("k",), 15.0, 2.0,
                              1.0, 1.0, {})
        if setup.notes.get("blocker") == "construction":
            break
    assert setup is not None and setup.notes.get("blocker") == "construction"
    cones = [a for a in setup.actors if a.kind == "traffic_cone"]
    path: LanePath = setup.ego.path
    s, lat = path.line.project(np.array([[a.x, a.y] for a in cones]))
    order = np.argsort(s)
    s, lat = s[order], lat[order]
    width = setup.layout.map.lane(path.lane_at(float(s[0]))).width
    line = lat[5:]  # after the 5 taper cones
    assert np.allclose(line, 0.5 * width - CONE_LINE_INSET_M, atol=0.05), line
    assert abs(lat[0] - (-0.5 * width + 0.3)) < 0.05 and np.all(np.diff(lat[:6]) > 0)
