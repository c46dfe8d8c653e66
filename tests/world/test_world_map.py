"""Road map: layouts are consistent, JSON round trip, shapely queries."""
from __future__ import annotations

import json

import numpy as np
import pytest
from shapely.geometry import Polygon

from scenes.world.layouts import LAYOUT_KINDS, build_layout
from scenes.world.road_map import RoadMap, map_path


@pytest.fixture(scope="module", params=LAYOUT_KINDS)
def layout(request):
    return build_layout(request.param, f"test-{request.param}", np.random.default_rng(11))


def test_ids_numeric_unique_and_links_symmetric(layout):
    m = layout.map
    ids = list(m.lanes) + list(m.roadblocks) + list(m.areas) + list(m.lines) + list(m.signal_heads)
    assert len(ids) == len(set(ids))
    assert all(i.isdigit() for i in ids)
    for lane in m.lanes.values():
        assert lane.id in m.roadblock(lane.roadblock_id).lane_ids
        for s in lane.successors:
            assert lane.id in m.lane(s).predecessors
            # successors start where the lane ends, heading continuous
            assert np.linalg.norm(m.lane(s).baseline[0, :2] - lane.baseline[-1, :2]) < 0.05
        spacing = np.linalg.norm(np.diff(lane.baseline[:, :2], axis=0), axis=1)
        assert spacing.max() < 1.3 and spacing.min() > 0.3
        assert Polygon(lane.polygon).is_valid
    for b in m.roadblocks.values():
        for o in b.outgoing:
            assert b.id in m.roadblock(o).incoming
        assert Polygon(b.polygon).is_valid


def test_intersection_covers_connectors(layout):
    m = layout.map
    connectors = [l for l in m.lanes.values() if l.kind == "lane_connector"]
    if layout.kind not in ("cross", "tee"):
        assert not connectors
        return
    (inter,) = m.areas_of("intersection")
    poly = Polygon(inter.polygon).buffer(1e-6)
    turns = {l.turn for l in connectors}
    assert turns == {"left", "straight", "right"}
    for c in connectors:
        assert poly.contains(Polygon(c.polygon))
        assert m.roadblock(c.roadblock_id).kind == "roadblock_connector"
    # every connector is controlled by exactly one phase of the signal plan
    (plan,) = m.signal_plans.values()
    flat = [c for ph in plan.phases for c in ph]
    assert sorted(flat) == sorted(c.id for c in connectors)


def test_json_round_trip(layout, tmp_path):
    m = layout.map
    path = m.save(tmp_path)
    assert path == map_path(tmp_path, m.name)
    back = RoadMap.load(tmp_path, m.name)
    assert back.to_dict() == m.to_dict()
    for lid, lane in m.lanes.items():
        assert np.array_equal(back.lane(lid).baseline, lane.baseline)
    assert json.loads(path.read_text())["format"] == "drivever-world-map/1"


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        RoadMap.load(tmp_path, "missing")
    (tmp_path / "maps").mkdir()
    (tmp_path / "maps" / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupt"):
        RoadMap.load(tmp_path, "bad")
    (tmp_path / "maps" / "old.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(ValueError, match="format"):
        RoadMap.load(tmp_path, "old")


def test_queries():
    layout = build_layout("straight", "q", np.random.default_rng(3))
    m = layout.map
    lane = m.lane(m.roadblock(layout.roads[0].fwd_blocks[1]).lane_ids[0])
    mid = lane.baseline[len(lane.baseline) // 2]
    assert m.lanes_containing(mid[:2]) == [lane.id]
    assert m.nearest_lane(mid[:2]) == lane.id
    # a point off the road: no lane contains it, the nearest lane is still found
    off = mid[:2] + 40.0 * np.array([np.cos(mid[2] - np.pi / 2), np.sin(mid[2] - np.pi / 2)])
    assert m.lanes_containing(off) == []
    assert m.nearest_lane(off) in m.lanes
    near = m.objects_within(mid[:2], 30.0, ("roadblock",))
    assert lane.roadblock_id in [i for i, _ in near]
    far = m.objects_within(mid[:2], 5.0)
    assert all(Polygon(m.polygon_of(i)).distance(Polygon([(mid[0] + 0.01, mid[1]), (mid[0], mid[1] + 0.01),
                                                           (mid[0] - 0.01, mid[1])])) <= 5.0 + 0.02
               for i, _ in far)


def test_layouts_are_seeded():
    a = build_layout("cross", "same", np.random.default_rng(5)).map.to_dict()
    b = build_layout("cross", "same", np.random.default_rng(5)).map.to_dict()
    c = build_layout("cross", "same", np.random.default_rng(6)).map.to_dict()
    assert a == b and a != c



def test_junction_area_builds_without_floating_point_errors(tmp_path):
    """navtrain seed 0 log 6 is a T junction whose convex hull has straight-angle vertices; its mitred shoulder
    buffer divided by zero in GEOS (a RuntimeWarning and a slightly wrong polygon) until they were dropped."""
    import warnings

    from scenes.world.generate import WorldConfig, generate_log

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        generate_log(tmp_path, "navtrain", 0, 6, image_size=(32, 18), config=WorldConfig(render=False))
    (map_file,) = (tmp_path / "maps").glob("*.json")
    for area in RoadMap.load(tmp_path, map_file.stem).areas.values():
        assert Polygon(area.polygon).is_valid
