"""The trajectories drawn onto one camera image: an SVG laid over the scene page's camera JPEG.

The human trajectory, and per planner (one `<g class="layer" data-planner=...>`, shown with the planner's tab) the
initial and refined trajectories with the first collision / off-road / TTC steps of their simulated paths, all
projected from the ego-frame ground plane with the log's calibration (scenes/camera_projection.py). Each trajectory is
a `<g class="traj" data-traj="initial|refined|human">`, which the page's check boxes show or hide. The SVG's user
units are the source image's pixels (viewBox from -0.5: pixel centres at integers), so it scales with the JPEG
whatever size the site copied it at.
"""
from __future__ import annotations

from html import escape

import numpy as np

from browser.bev import EVENT_LABEL, SIM_DT_S, TRAJECTORY_STYLE, PlanLayer
from scenes.camera_projection import CameraCalibration, ground_points, project_polyline, visible_points

OVERLAY_TRAJECTORIES = ("initial", "refined", "human")  # the check boxes of the scene page, in this order
_EVENT_FILL = {"collision_step": None, "offroad_step": "#ff9f1c", "ttc_step": "#ffd400"}


def _fmt(p: np.ndarray) -> str:
    return " ".join(f"{x:.2f},{y:.2f}" for x, y in p)


def _line(pieces: list[np.ndarray], colour: str, dash: str = "", width: float = 2.5, title: str = "") -> str:
    """Each visible piece as a dark halo under the coloured line; strokes in screen pixels (non-scaling)."""
    da = f' stroke-dasharray="{dash}"' if dash else ""
    tip = f"<title>{escape(title)}</title>" if title else ""
    out = []
    for piece in pieces:
        pts = _fmt(piece)
        out.append(f'<polyline points="{pts}" fill="none" stroke="#000" stroke-opacity="0.55" '
                   f'stroke-width="{width + 2:g}" stroke-linejoin="round" stroke-linecap="round" '
                   f'vector-effect="non-scaling-stroke"/>'
                   f'<polyline points="{pts}" fill="none" stroke="{colour}" stroke-width="{width:g}"{da} '
                   f'stroke-linejoin="round" stroke-linecap="round" vector-effect="non-scaling-stroke">{tip}'
                   f'</polyline>')
    return "".join(out)


def _ground(poses: np.ndarray) -> np.ndarray:
    """The ground-plane polyline of a trajectory: from the ego's rear axle (0, 0) through its poses."""
    return ground_points(np.vstack([[0.0, 0.0], np.asarray(poses)[:, :2]]))


def _marker(kind: str, u: float, v: float, size: float, colour: str, title: str) -> str:
    s = size
    if kind == "collision_step":  # a cross
        d = f"M{u - s:.2f},{v - s:.2f}L{u + s:.2f},{v + s:.2f}M{u - s:.2f},{v + s:.2f}L{u + s:.2f},{v - s:.2f}"
        shape = (f'<path d="{d}" stroke="#000" stroke-width="4.5" vector-effect="non-scaling-stroke"/>'
                 f'<path d="{d}" stroke="{colour}" stroke-width="2.5" vector-effect="non-scaling-stroke"/>')
    elif kind == "offroad_step":  # a square
        shape = (f'<rect x="{u - s:.2f}" y="{v - s:.2f}" width="{2 * s:.2f}" height="{2 * s:.2f}" '
                 f'fill="{_EVENT_FILL[kind]}" stroke="{colour}" stroke-width="2" vector-effect="non-scaling-stroke"/>')
    else:  # a diamond
        shape = (f'<polygon points="{u:.2f},{v - 1.4 * s:.2f} {u + s:.2f},{v:.2f} {u:.2f},{v + 1.4 * s:.2f} '
                 f'{u - s:.2f},{v:.2f}" fill="{_EVENT_FILL[kind]}" stroke="{colour}" stroke-width="2" '
                 f'vector-effect="non-scaling-stroke"/>')
    return f'<g class="event" data-event="{kind}"><title>{escape(title)}</title>{shape}</g>'


def _trajectory(name: str, poses: np.ndarray | None, calibration: CameraCalibration, width: int, height: int,
                path: np.ndarray | None = None, events: dict | None = None, title: str = "",
                ungated: np.ndarray | None = None) -> str:
    """`<g class="traj" data-traj=name>`: the polyline from the ego (0, 0) through the poses, a dot per visible
    pose, and the event markers at their steps of the simulated path; without poses, `ungated` (the step with the
    gate open) thin and dashed, as in the BEV."""
    out = [f'<g class="traj" data-traj="{name}">']
    colour = TRAJECTORY_STYLE[name]
    if poses is None and ungated is not None and np.all(np.isfinite(ungated[:, :2])):
        out.append(_line(project_polyline(calibration, _ground(ungated), width, height), colour, "5 4", 1.5,
                         f"{title}: the step DriveVer would take with the gate open (gate closed here)"))
    if poses is not None and np.all(np.isfinite(np.asarray(poses)[:, :2])):
        ground = _ground(poses)
        out.append(_line(project_polyline(calibration, ground, width, height), colour,
                         "7 4" if name == "human" else ""))
        uv, seen = visible_points(calibration, ground[1:], width, height)
        r = width / 160.0
        out.extend(f'<circle cx="{u:.2f}" cy="{v:.2f}" r="{r:.2f}" fill="{colour}" stroke="#000" '
                   f'stroke-width="1" vector-effect="non-scaling-stroke"/>' for u, v in uv[seen])
        for kind, step in (events or {}).items():
            if step is None or step < 0 or path is None or not np.all(np.isfinite(path[int(step)])):
                continue
            uv, seen = visible_points(calibration, ground_points(path[int(step)][None]), width, height)
            if seen[0]:
                out.append(_marker(kind, float(uv[0, 0]), float(uv[0, 1]), width / 70.0, colour,
                                   f"{title} {name}: {EVENT_LABEL[kind]} at t = {int(step) * SIM_DT_S:.1f} s"))
    out.append("</g>")
    return "".join(out)


def camera_overlay_svg(calibration: CameraCalibration, width: int, height: int, human: np.ndarray,
                       layers: dict[str, PlanLayer], labels: dict | None = None) -> str:
    """The overlay SVG of one camera whose source image is width x height pixels."""
    labels = labels or {}
    out = [(f'<svg xmlns="http://www.w3.org/2000/svg" class="overlay" viewBox="-0.5 -0.5 {width} {height}" '
            f'preserveAspectRatio="none" aria-hidden="true">'),
           _trajectory("human", human, calibration, width, height)]
    for planner, layer in layers.items():
        label = labels.get(planner, planner)
        out.append(f'<g class="layer" data-planner="{escape(planner)}">')
        for name, poses, path, events in (("initial", layer.initial, layer.initial_path, layer.initial_events),
                                          ("refined", layer.refined, layer.refined_path, layer.refined_events)):
            out.append(_trajectory(name, poses, calibration, width, height, path, events, label,
                                   layer.ungated if name == "refined" else None))
        out.append("</g>")
    out.append("</svg>")
    return "".join(out)
