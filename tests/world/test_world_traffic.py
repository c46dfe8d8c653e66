"""Traffic lights, IDM behaviour and the human driver."""
from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import Polygon

from scenes.world.episode import run_episode
from scenes.world.layouts import build_layout
from scenes.world.scenarios import SCENARIOS, setup_episode
from scenes.world.traffic import IdmParams, SignalController, idm_accel


def test_conflicting_connectors_never_green_together():
    layout = build_layout("cross", "sig", np.random.default_rng(8))
    m = layout.map
    sig = SignalController(m, offset_s=3.3)
    conns = [l for l in m.lanes.values() if l.kind == "lane_connector"]
    polys = {c.id: Polygon(c.polygon) for c in conns}
    source = {c.id: m.lane(c.predecessors[0]).roadblock_id for c in conns}
    conflicts = [(a.id, b.id) for i, a in enumerate(conns) for b in conns[i + 1:]
                 if source[a.id] != source[b.id] and polys[a.id].intersects(polys[b.id])]
    assert conflicts
    seen_green = set()
    for t in np.arange(0.0, 120.0, 0.5):
        st = sig.states(t)
        assert set(st) == set(polys)
        go = {c for c, s in st.items() if s != "red"}
        seen_green |= go
        for a, b in conflicts:
            assert not (a in go and b in go)
    assert seen_green == set(polys)  # every connector gets green once per cycle


def test_idm_free_road_and_stop():
    p = IdmParams()
    assert idm_accel(0.0, 10.0, np.inf, 0.0, p) == pytest.approx(p.a_max)
    assert idm_accel(10.0, 10.0, np.inf, 0.0, p) == pytest.approx(0.0)
    assert idm_accel(10.0, 10.0, 10.0, 0.0, p) < -p.b_comf  # closing on a stopped car: brake hard


@pytest.mark.parametrize("scenario", ["red_light_stop", "stopped_leader", "hard_brake"])
def test_ego_stops_or_brakes_without_collision(scenario):
    for seed in range(3):
        rng = np.random.default_rng([seed, 99])
        setup = setup_episode(scenario, None, rng, "t", ("t", seed), 15.0, 2.0, 1.0, 1.0, {})
        rec = run_episode(setup, 31, 20, rng, ("t", seed))
        assert rec.collisions == 0
        v = rec.dynamics[:, 0]
        if scenario != "hard_brake":
            assert v.min() < 0.5  # comes to a stop
        assert rec.dynamics[:, 2].min() < -1.0


def test_red_light_is_respected():
    """In red_light_stop episodes the ego never crosses a stop line while its connector is red."""
    for seed in range(3):
        rng = np.random.default_rng([seed, 5])
        setup = setup_episode("red_light_stop", None, rng, "t", ("t", seed), 15.0, 2.0, 1.0, 1.0, {})
        rec = run_episode(setup, 31, 20, rng, ("t", seed))
        m = setup.layout.map
        conn = next(l for l in setup.ego.path.lane_ids if m.lane(l).kind == "lane_connector")
        entry = Polygon(m.lane(conn).polygon)
        from shapely.geometry import Point
        for f, step in enumerate(rec.frame_steps):
            front = rec.poses[step, :2] + 4.0 * np.array([np.cos(rec.poses[step, 2]), np.sin(rec.poses[step, 2])])
            if rec.frame_lights[f][conn] == "red" and entry.contains(Point(*front)):
                # allowed only when it entered before the light turned red (it was moving through)
                assert rec.dynamics[f, 0] > 3.0


def test_drivers_differ_between_logs():
    speeds = []
    for seed in range(4):
        rng = np.random.default_rng([seed, 1])
        setup = setup_episode("free_flow", "straight", rng, "t", ("t", seed), 15.0, 2.0, 0.0, 0.0, {})
        rec = run_episode(setup, 20, 20, rng, ("t", seed), inflow_per_s=0.0)
        speeds.append(rec.dynamics[-1, 0])
        assert abs(rec.dynamics[:, 2]).max() < 2.0  # gentle
    assert np.ptp(speeds) > 0.5


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_every_scenario_runs(scenario):
    rng = np.random.default_rng([3, 3])
    setup = setup_episode(scenario, None, rng, "t", ("t", 3), 10.0, 1.0, 0.5, 0.5, {})
    rec = run_episode(setup, 15, 10, rng, ("t", 3))
    assert rec.poses.shape[0] == 10 + 5 * 14 + 2 and np.all(np.isfinite(rec.poses))
    assert rec.collisions == 0


def test_every_scenario_has_one_setup_and_a_layout_it_takes():
    from scenes.world.scenarios import SETUPS

    assert set(SETUPS) == set(SCENARIOS)
    with pytest.raises(ValueError, match="layout"):  # a turn needs a junction
        setup_episode("turn_left", "straight", np.random.default_rng(0), "t", ("t", 0), 10.0, 1.0, 0.5, 0.5, {})
    with pytest.raises(ValueError, match="unknown scenario"):
        setup_episode("nope", None, np.random.default_rng(0), "t", ("t", 0), 10.0, 1.0, 0.5, 0.5, {})


@pytest.mark.parametrize("scenario", ["turn_left", "red_light_stop", "amber_red_cross", "stopped_leader", "merge"])
def test_a_setup_is_what_its_scenario_says(scenario):
    """Junction scenarios start on an approach making their turn; the others carry their event's actors."""
    setup = setup_episode(scenario, None, np.random.default_rng([7, 1]), "t", ("t", 7), 15.0, 2.0, 0.5, 0.5, {})
    assert setup.scenario == scenario and setup.notes["layout"] in SCENARIOS[scenario][1]
    if scenario == "turn_left":
        assert setup.notes["turn"] == "left"
    if scenario in ("amber_red_cross", "merge"):
        assert setup.notes["event"] == scenario and not setup.ego.allow_lane_change
    if scenario == "stopped_leader":
        assert not setup.ego.allow_lane_change and any(getattr(a, "stalled", False) for a in setup.actors)
