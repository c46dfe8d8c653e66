"""Bird's-eye view of one scene as an SVG written in Python: map, objects and their motion, and per planner a layer
with the initial (red) and refined (blue) trajectories and the first collision / off-road / TTC event marked.

SVG rather than matplotlib: a full run has 569 scenes x 5 planners and matplotlib takes about half a second per
figure; string building takes milliseconds and the browser scales the result without blur. The map colours and the
ego-frame convention (x forward drawn up, y left) are those of `drivever show` (scenes/visualize.py).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from html import escape

import numpy as np

from scenes.dataclasses import global_to_local
from scenes.metric_cache import MetricCache
from scenes.vehicle import PACIFICA
from scenes.visualize import _FILL, _box
from scoring.trajectory import NUM_SAMPLES, SAMPLE_INTERVAL_S

SIM_DT_S = SAMPLE_INTERVAL_S  # the scorer's simulation step [s]
EVENT_LABEL = {"collision_step": "first at-fault collision", "offroad_step": "first off-road step (DAC)",
               "ttc_step": "first TTC violation"}
# objects in colours the trajectories do not use (drivever show draws vehicles blue, here the refined colour)
OBJECT_COLOURS = {"vehicle": "#5f6b7a", "pedestrian": "#e377c2", "bicycle": "#8c564b"}
_GRID = 'stroke="#00000014" stroke-width="0.1"'
TRAJECTORY_STYLE = {"initial": "#d62728", "refined": "#1f4fd6", "human": "#2ca02c"}


@dataclass(frozen=True)
class PlanLayer:
    """One planner's trajectories in the ego frame: (8, 3) poses, (NUM_SAMPLES, 2) simulated paths, event steps
    (-1: none)."""

    initial: np.ndarray
    refined: np.ndarray | None  # None when the gate stayed closed (nothing moved)
    initial_path: np.ndarray | None = None
    refined_path: np.ndarray | None = None
    initial_events: dict = field(default_factory=dict)  # event name -> step
    refined_events: dict = field(default_factory=dict)
    ungated: np.ndarray | None = None  # the step DriveVer would have taken with the gate open (no-gate ablation)


def _pts(local_xy: np.ndarray) -> np.ndarray:
    """Ego frame (x fwd, y left) -> SVG user units (right, down), in metres."""
    local_xy = np.asarray(local_xy, dtype=np.float64)
    return np.column_stack([-local_xy[:, 1], -local_xy[:, 0]])


def _fmt(p: np.ndarray) -> str:
    return " ".join(f"{x:.2f},{y:.2f}" for x, y in p)


def radius_for(trajectories: list[np.ndarray], lo: float = 15.0, hi: float = 50.0) -> float:
    """Half-width [m] of the view: the trajectories' reach plus a margin, within [lo, hi]."""
    reach = max([float(np.max(np.abs(t[:, :2]))) for t in trajectories if t is not None and len(t)] + [10.0])
    return float(min(hi, max(lo, 0.8 * reach + 8.0)))


def _in_view(p: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> bool:
    return bool(p[:, 0].max() >= x0 and p[:, 0].min() <= x1 and p[:, 1].max() >= y0 and p[:, 1].min() <= y1)


def _marker(kind: str, x: float, y: float, colour: str, title: str) -> str:
    s = 1.1
    if kind == "collision_step":  # a cross
        d = (f"M{x - s:.2f},{y - s:.2f}L{x + s:.2f},{y + s:.2f}M{x - s:.2f},{y + s:.2f}L{x + s:.2f},{y - s:.2f}")
        shape = f'<path d="{d}" stroke="#000" stroke-width="0.9"/><path d="{d}" stroke="{colour}" stroke-width="0.5"/>'
    elif kind == "offroad_step":  # a square
        shape = (f'<rect x="{x - s:.2f}" y="{y - s:.2f}" width="{2 * s:.2f}" height="{2 * s:.2f}" fill="#ff9f1c" '
                 f'stroke="{colour}" stroke-width="0.4"/>')
    else:  # a diamond
        shape = (f'<polygon points="{x:.2f},{y - 1.4 * s:.2f} {x + s:.2f},{y:.2f} {x:.2f},{y + 1.4 * s:.2f} '
                 f'{x - s:.2f},{y:.2f}" fill="#ffd400" stroke="{colour}" stroke-width="0.4"/>')
    return f'<g class="event"><title>{escape(title)}</title>{shape}</g>'


def _trajectory(poses: np.ndarray, colour: str, width: float = 0.45, dash: str = "") -> str:
    p = _pts(np.vstack([[0.0, 0.0], np.asarray(poses)[:, :2]]))
    dots = "".join(f'<circle cx="{x:.2f}" cy="{y:.2f}" r="0.45" fill="{colour}"/>' for x, y in p[1:])
    da = f' stroke-dasharray="{dash}"' if dash else ""
    return (f'<polyline points="{_fmt(p)}" fill="none" stroke="{colour}" stroke-width="{width}"{da} '
            f'stroke-linejoin="round"/>' + dots)


def _layer(planner: str, layer: PlanLayer, label: str) -> str:
    out = [f'<g class="layer" data-planner="{escape(planner)}">']
    if layer.refined is None and layer.ungated is not None and np.all(np.isfinite(layer.ungated)):
        p = _pts(np.vstack([[0.0, 0.0], layer.ungated[:, :2]]))
        out.append(f'<polyline points="{_fmt(p)}" fill="none" stroke="{TRAJECTORY_STYLE["refined"]}" '
                   f'stroke-width="0.3" stroke-dasharray="1 0.7" opacity="0.7"><title>{escape(label)}: the step '
                   f'DriveVer would take with the gate open (gate closed here)</title></polyline>')
    for name, poses, path, events in (("initial", layer.initial, layer.initial_path, layer.initial_events),
                                      ("refined", layer.refined, layer.refined_path, layer.refined_events)):
        if poses is None:
            continue
        colour = TRAJECTORY_STYLE[name]
        if path is not None and np.all(np.isfinite(path)):
            out.append(f'<polyline points="{_fmt(_pts(path))}" fill="none" stroke="{colour}" stroke-width="0.18" '
                       f'stroke-dasharray="0.6 0.5" opacity="0.8"/>')
        out.append(_trajectory(poses, colour))
        for kind, step in events.items():
            if step is None or step < 0 or path is None or not np.all(np.isfinite(path[int(step)])):
                continue
            x, y = _pts(path[int(step)][None])[0]
            out.append(_marker(kind, x, y, colour, f"{label} {name}: {EVENT_LABEL[kind]} at "
                                                  f"t = {int(step) * SIM_DT_S:.1f} s"))
    out.append("</g>")
    return "".join(out)


def bev_svg(cache: MetricCache, human: np.ndarray, layers: dict[str, PlanLayer], labels: dict | None = None,
            width_px: int = 520) -> str:
    """The SVG text: map, red lights, objects at t0 with their track over the horizon (dashed box: last observed
    pose), ego, the human trajectory and one `<g class="layer" data-planner=...>` per planner."""
    labels = labels or {}
    trajs = [human] + [t for lay in layers.values() for t in (lay.initial, lay.refined) if t is not None]
    r = radius_for(trajs)
    x0, y0, x1, y1 = -r, -1.5 * r, r, 0.5 * r  # view in SVG units: forward 1.5 r, backward 0.5 r
    origin = cache.ego_state[:3]

    def to_svg(global_xy: np.ndarray) -> np.ndarray:
        local = global_to_local(np.column_stack([global_xy, np.zeros(len(global_xy))]), origin)
        return _pts(local[:, :2])

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" class="bev" viewBox="{x0:.1f} {y0:.1f} {2 * r:.1f} {2 * r:.1f}" '
           f'width="{width_px}" height="{width_px}" role="img" aria-label="bird\'s-eye view">',
           f'<rect x="{x0:.1f}" y="{y0:.1f}" width="{2 * r:.1f}" height="{2 * r:.1f}" fill="#f7f7f2"/>']
    for kind in ("roadblock", "carpark_area", "intersection", "drivable_area"):
        for poly in cache.polygons_of_type(kind):
            p = to_svg(poly.polygon)
            if _in_view(p, x0, y0, x1, y1):
                out.append(f'<polygon points="{_fmt(p)}" fill="{_FILL[kind]}"/>')
    route = set(cache.route_lane_ids)
    for poly in cache.polygons_of_type("lane", "lane_connector"):
        p = to_svg(poly.polygon)
        if _in_view(p, x0, y0, x1, y1):
            colour = "#7fb07f" if poly.id in route else "#a8a8a8"
            out.append(f'<polygon points="{_fmt(p)}" fill="none" stroke="{colour}" stroke-width="0.12"/>')
    for rid in cache.red_lights[0]:
        p = to_svg(cache.polygon_by_id(rid).polygon)
        if _in_view(p, x0, y0, x1, y1):
            out.append(f'<polygon points="{_fmt(p)}" fill="#ff000055"><title>red light at t0</title></polygon>')
    c = to_svg(cache.centerline[:, :2])
    out.append(f'<polyline points="{_fmt(c)}" fill="none" stroke="#606060" stroke-width="0.15" '
               f'stroke-dasharray="0.8 0.8"/>')
    # grid every 10 m
    for g in np.arange(np.ceil(x0 / 10) * 10, x1 + 1e-6, 10):
        out.append(f'<line x1="{g:.1f}" y1="{y0:.1f}" x2="{g:.1f}" y2="{y1:.1f}" {_GRID}/>')
    for g in np.arange(np.ceil(y0 / 10) * 10, y1 + 1e-6, 10):
        out.append(f'<line x1="{x0:.1f}" y1="{g:.1f}" x2="{x1:.1f}" y2="{g:.1f}" {_GRID}/>')
    obs = cache.observation
    horizon = min(obs.num_steps, NUM_SAMPLES)
    for j in range(obs.num_tracks):
        steps = np.flatnonzero(obs.present[:horizon, j])
        if not len(steps) or steps[0] != 0:
            continue
        colour = OBJECT_COLOURS.get(obs.types[j], "#ff7f0e")
        box0 = to_svg(_box(obs.x[0, j], obs.y[0, j], obs.heading[0, j], obs.length[j], obs.width[j]))
        if not _in_view(box0, x0 - 20, y0 - 20, x1 + 20, y1 + 20):
            continue
        track = to_svg(np.column_stack([obs.x[steps, j], obs.y[steps, j]]))
        last = steps[-1]
        if np.hypot(*(track[-1] - track[0])) > 0.5:  # moving: its track and its last observed box
            out.append(f'<polyline points="{_fmt(track)}" fill="none" stroke="{colour}" stroke-width="0.25" '
                       f'opacity="0.6"/>')
            box1 = to_svg(_box(obs.x[last, j], obs.y[last, j], obs.heading[last, j], obs.length[j], obs.width[j]))
            out.append(f'<polygon points="{_fmt(box1)}" fill="none" stroke="{colour}" stroke-width="0.15" '
                       f'stroke-dasharray="0.5 0.4"/>')
        speed = float(np.hypot(obs.vx[0, j], obs.vy[0, j]))
        out.append(f'<polygon points="{_fmt(box0)}" fill="{colour}" fill-opacity="0.85"><title>'
                   f'{escape(obs.types[j])} {escape(obs.tokens[j])}: {speed:.1f} m/s at t0, seen until '
                   f't = {last * SIM_DT_S:.1f} s</title></polygon>')
    ego = _pts(_box(PACIFICA.rear_axle_to_center, 0.0, 0.0, PACIFICA.length, PACIFICA.width)[:, :2])
    out.append(f'<polygon points="{_fmt(ego)}" fill="#2ca02c" fill-opacity="0.5" stroke="#1b6b1b" '
               f'stroke-width="0.1"><title>ego at t0</title></polygon>')
    out.append(f'<g class="human">{_trajectory(human, TRAJECTORY_STYLE["human"], 0.4, "1 0.5")}</g>')
    for planner, layer in layers.items():
        out.append(_layer(planner, layer, labels.get(planner, planner)))
    bar_x, bar_y = x0 + 2, y1 - 2  # 10 m scale bar
    out.append(f'<line x1="{bar_x:.1f}" y1="{bar_y:.1f}" x2="{bar_x + 10:.1f}" y2="{bar_y:.1f}" stroke="#000" '
               f'stroke-width="0.3"/><text x="{bar_x:.1f}" y="{bar_y - 0.8:.1f}" font-size="2" '
               f'font-family="sans-serif">10 m</text>')
    out.append("</svg>")
    return "".join(out)
