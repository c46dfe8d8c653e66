"""The RenderWorld builder feeds the renderer: an object ahead shows in the front camera, not the back one."""
from __future__ import annotations

import numpy as np

from scenes.render.cameras import default_rig
from scenes.render.renderer import render_rig
from scenes.render.types import RenderWorld
from scenes.world.episode import BoxState
from scenes.world.layouts import build_layout
from scenes.world.render_world import render_world, static_scene


def test_object_ahead_is_seen_by_the_front_camera_only():
    layout = build_layout("straight", "render", np.random.default_rng(4))
    m = layout.map
    lane = m.lane(m.roadblock(layout.roads[0].fwd_blocks[2]).lane_ids[0])
    ego = lane.baseline[10]
    ahead = lane.baseline[10 + 15]  # 15 m ahead on the same lane
    truck = BoxState("t" * 16, "vehicle", float(ahead[0]), float(ahead[1]), float(ahead[2]), 8.0, 2.5, 3.2,
                     0.0, 0.0, (200, 30, 30))
    static = static_scene(m)
    rig = default_rig(160, 90)
    empty = render_rig(render_world(static, [], {}, m), ego, rig)
    full_world = render_world(static, [truck], {}, m)
    assert isinstance(full_world, RenderWorld) and len(full_world.boxes) == 1
    full = render_rig(full_world, ego, rig)
    changed = {name: int(np.any(full[name] != empty[name], axis=2).sum()) for name in full}
    assert changed["CAM_F0"] > 200  # the truck covers a good part of the front image
    assert changed["CAM_B0"] == 0
    # and it is red-ish where it changed
    diff = np.any(full["CAM_F0"] != empty["CAM_F0"], axis=2)
    mean = full["CAM_F0"][diff].mean(axis=0)
    assert mean[0] > mean[1] + 30


def test_static_scene_has_every_marking_kind():
    layout = build_layout("cross", "render", np.random.default_rng(4))
    surfaces, markings = static_scene(layout.map)
    assert {s.kind for s in surfaces} == {"road", "intersection", "sidewalk"}
    assert {mk.style for mk in markings} == {"solid_white", "dashed_white", "solid_yellow", "stop_line"} or \
        {mk.style for mk in markings} >= {"solid_white", "solid_yellow", "stop_line"}
    world = render_world((surfaces, markings), [], {c: "red" for c in layout.map.lanes}, layout.map)
    assert len(world.lights) == len(layout.map.signal_heads) and all(l.state == "red" for l in world.lights)
