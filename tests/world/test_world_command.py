"""Driving command derivation (navsim-reference.md 1.2) on hand-made routes and centerlines."""
from __future__ import annotations

import numpy as np
import pytest

from scenes.world.command import LEFT, RIGHT, STRAIGHT, UNKNOWN, command_from_centerline, driving_command
from scenes.world.geometry import arc_points, headings_of
from scenes.world.layouts import build_layout
from scenes.world.route import dedupe


def _line(points):
    points = np.asarray(points, dtype=float)
    return np.column_stack([points, np.unwrap(headings_of(points))])


def test_straight_centerline_is_straight():
    cl = _line(np.stack([np.linspace(0, 100, 101), np.zeros(101)], axis=1))
    assert command_from_centerline(cl, (10.0, 0.3, 0.0)) == STRAIGHT


@pytest.mark.parametrize("sweep, expected", [(np.pi / 2, LEFT), (-np.pi / 2, RIGHT)])
def test_turn_centerline(sweep, expected):
    straight = np.stack([np.linspace(-10, 0, 11), np.zeros(11)], axis=1)
    center = (0.0, 12.0 * np.sign(sweep))
    arc = arc_points(center, 12.0, -np.sign(sweep) * np.pi / 2, sweep, 1.0)
    cl = _line(np.concatenate([straight, arc[1:]]))
    assert command_from_centerline(cl, (-5.0, 0.0, 0.0)) == expected


def test_lateral_threshold_two_metres():
    # a gentle curve whose point 20 m ahead is ~1.5 m (straight) or ~2.5 m (left) to the side
    for radius, expected in ((133.0, STRAIGHT), (80.0, LEFT)):
        cl = _line(arc_points((0.0, radius), radius, -np.pi / 2, 0.6, 0.5))
        assert command_from_centerline(cl, (0.0, 0.0, 0.0)) == expected


def _junction_route(layout, turn):
    m = layout.map
    for arm in layout.roads:
        last = m.roadblock(arm.bwd_blocks[-1])
        for lid in last.lane_ids:
            for c in m.lane(lid).successors:
                if m.lane(c).turn == turn:
                    out_block = m.roadblock(m.lane(c).roadblock_id).outgoing[0]
                    out_arm = next(r for r in layout.roads if r.fwd_blocks and r.fwd_blocks[0] == out_block)
                    route = dedupe(arm.bwd_blocks + [m.lane(c).roadblock_id] + out_arm.fwd_blocks)
                    return route, m.lane(lid)
    raise AssertionError(f"no {turn} movement")


@pytest.mark.parametrize("turn, expected", [("left", LEFT), ("straight", STRAIGHT), ("right", RIGHT)])
def test_routes_through_a_junction(turn, expected):
    layout = build_layout("cross", "cmd", np.random.default_rng(2))
    route, lane = _junction_route(layout, turn)
    near_stop = lane.baseline[-4]  # 3 m before the stop line
    assert driving_command(layout.map, route, near_stop) == expected
    far = lane.baseline[max(0, len(lane.baseline) - 45)]  # ~44 m before: the turn is beyond 20 m
    assert driving_command(layout.map, route, far) == STRAIGHT


def test_no_route_is_unknown():
    layout = build_layout("straight", "cmd", np.random.default_rng(2))
    pose = layout.map.lane(layout.map.roadblock(layout.roads[0].fwd_blocks[0]).lane_ids[0]).baseline[5]
    assert driving_command(layout.map, [], pose) == UNKNOWN
    assert driving_command(layout.map, ["no-such-block"], pose) == UNKNOWN
    assert driving_command(layout.map, layout.roads[0].fwd_blocks, pose) == STRAIGHT
