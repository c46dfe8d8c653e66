"""Turn the map and the boxes of one instant into the renderer's `RenderWorld` (scenes/render/types.py)."""
from __future__ import annotations

from typing import Iterable

import numpy as np

from scenes.render.types import Box, Marking, RenderWorld, Surface, TrafficLight
from scenes.world.road_map import RoadMap

LINE_WIDTHS_M = {"solid_white": 0.15, "dashed_white": 0.15, "solid_yellow": 0.2, "stop_line": 0.45}
ZEBRA_WIDTH_M = 0.5  # [m] crosswalk bar width
ZEBRA_PITCH_M = 1.1  # [m] bar spacing
LIGHT_STATE_OF = {"green": "green", "yellow": "yellow", "red": "red"}


def static_scene(road_map: RoadMap) -> tuple[tuple[Surface, ...], tuple[Marking, ...]]:
    """Ground surfaces and painted lines of the whole map (computed once per log)."""
    surfaces = [Surface(a.polygon, "sidewalk") for a in road_map.areas_of("walkway")]
    surfaces += [Surface(a.polygon, "carpark") for a in road_map.areas_of("carpark_area")]
    surfaces += [Surface(b.polygon, "road") for b in road_map.roadblocks.values() if b.kind == "roadblock"]
    surfaces += [Surface(a.polygon, "intersection") for a in road_map.areas_of("intersection")]
    markings = [Marking(f.polyline, f.style, LINE_WIDTHS_M[f.style]) for f in road_map.lines.values()]
    for cw in road_map.areas_of("crosswalk"):
        markings.extend(zebra(cw.polygon))
    return tuple(surfaces), tuple(markings)


def zebra(quad: np.ndarray) -> list[Marking]:
    """Bars of a crosswalk quad whose first edge (corner 0 -> 1) spans the road."""
    c0, c1, _, c3 = quad[:4]
    span = c1 - c0
    n = float(np.linalg.norm(span))
    out = []
    for u in np.arange(0.5 * ZEBRA_PITCH_M, n - 0.3, ZEBRA_PITCH_M):
        a = c0 + span * (u / n)
        out.append(Marking(np.stack([a, a + (c3 - c0)]), "solid_white", ZEBRA_WIDTH_M))
    return out


def render_world(static: tuple, boxes: Iterable, lights: dict[str, str], road_map: RoadMap) -> RenderWorld:
    """A `RenderWorld` for one instant: the static scene, every box (BoxState-like) and every signal head."""
    surfaces, markings = static
    render_boxes = tuple(
        Box(x=b.x, y=b.y, heading=b.heading, length=b.length, width=b.width, height=b.height, kind=b.kind,
            color=tuple(int(c) for c in b.color))
        for b in boxes
    )
    heads = []
    for h in road_map.signal_heads.values():
        state = lights.get(h.connector_ids[0], "green") if h.connector_ids else "green"
        heads.append(TrafficLight(x=h.x, y=h.y, heading=h.heading, state=LIGHT_STATE_OF[state]))
    return RenderWorld(surfaces=surfaces, markings=markings, boxes=render_boxes, lights=tuple(heads))
