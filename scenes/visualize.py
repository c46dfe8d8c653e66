"""`drivever show`: the four camera images of a scene beside a bird's-eye view of its metric cache, the trajectories
drawn in both (on the cameras projected from the ground plane with the log's calibration)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from scenes.atomic import atomic_savefig
from scenes.camera_projection import CameraCalibration, ground_points, project_polyline, visible_points
from scenes.dataclasses import RENDERED_CAMERAS, SceneFilter, global_to_local
from scenes.loader import SceneLoader
from scenes.metric_cache import AGENT_TYPES, MetricCache, cache_path, load_metric_cache
from scenes.vehicle import PACIFICA

_FILL = {"roadblock": "#d9d9d9", "intersection": "#c6c6d6", "carpark_area": "#d6d0c0", "drivable_area": "#e0e0e0"}
_OBJECT_COLOURS = {"vehicle": "#1f77b4", "pedestrian": "#d62728", "bicycle": "#9467bd"}


def _box(cx, cy, heading, length, width) -> np.ndarray:
    c, s = np.cos(heading), np.sin(heading)
    dx = np.array([1, -1, -1, 1]) * length / 2
    dy = np.array([1, 1, -1, -1]) * width / 2
    return np.stack([cx + c * dx - s * dy, cy + s * dx + c * dy], -1)


def draw_bev(ax, cache: MetricCache, radius: float = 50.0, trajectories: dict | None = None) -> None:
    """Map, objects at t0, red lights and trajectories in the ego frame (x forward drawn up)."""
    origin = cache.ego_state[:3]

    def to_plot(xy: np.ndarray) -> np.ndarray:  # ego frame (x fwd, y left) -> plot (right, up)
        local = global_to_local(np.column_stack([xy, np.zeros(len(xy))]), origin)
        return np.column_stack([-local[:, 1], local[:, 0]])

    for kind in ("roadblock", "carpark_area", "intersection", "drivable_area"):
        for p in cache.polygons_of_type(kind):
            ax.fill(*to_plot(p.polygon).T, color=_FILL[kind], zorder=1)
    route = set(cache.route_lane_ids)
    for p in cache.polygons_of_type("lane", "lane_connector"):
        pts = to_plot(np.vstack([p.polygon, p.polygon[:1]]))
        ax.plot(*pts.T, color="#8fbf8f" if p.id in route else "#a0a0a0", lw=0.6, zorder=2)
    for rid in cache.red_lights[0]:
        ax.fill(*to_plot(cache.polygon_by_id(rid).polygon).T, color="#ff000055", zorder=2)
    ax.plot(*to_plot(cache.centerline[:, :2]).T, color="#606060", lw=0.8, ls=":", zorder=3)
    obs = cache.observation
    for j in np.flatnonzero(obs.present[0]):
        corners = _box(obs.x[0, j], obs.y[0, j], obs.heading[0, j], obs.length[j], obs.width[j])
        colour = _OBJECT_COLOURS.get(obs.types[j], "#ff7f0e")
        ax.fill(*to_plot(corners).T, color=colour, alpha=0.9 if obs.types[j] in AGENT_TYPES else 0.6, zorder=4)
    ego_centre = PACIFICA.rear_axle_to_center
    ego = _box(ego_centre, 0.0, 0.0, PACIFICA.length, PACIFICA.width)
    ax.fill(-ego[:, 1], ego[:, 0], color="#2ca02c", alpha=0.5, zorder=5)
    for name, (local, style) in (trajectories or {}).items():
        pts = np.vstack([[0, 0], np.asarray(local)[:, :2]])
        ax.plot(-pts[:, 1], pts[:, 0], style, lw=2, label=name, zorder=6)
    if trajectories:
        ax.legend(loc="lower right", fontsize=7)
    ax.set_xlim(-radius, radius)
    ax.set_ylim(-radius * 0.5, radius * 1.5)
    ax.set_aspect("equal")
    ax.set_xlabel("left <- y [m] -> right")
    ax.set_ylabel("x forward [m]")


def draw_camera_trajectories(ax, calibration: CameraCalibration, width: int, height: int,
                             trajectories: dict) -> None:
    """`draw_bev`'s trajectories (name -> (ego-frame poses, matplotlib format)) on a camera image drawn with
    `imshow` (pixel centres at integers), from the ego (0, 0) along the ground; parts behind the camera or outside
    the width x height image are left out."""
    import matplotlib.patheffects as pe

    halo = [pe.Stroke(linewidth=3.5, foreground="black", alpha=0.5), pe.Normal()]
    for local, style in trajectories.values():
        ground = ground_points(np.vstack([[0.0, 0.0], np.asarray(local)[:, :2]]))
        for piece in project_polyline(calibration, ground, width, height):  # the line of `style`, no markers
            ax.plot(piece[:, 0], piece[:, 1], style, lw=2, zorder=6, path_effects=halo)[0].set_marker("None")
        uv, seen = visible_points(calibration, ground[1:], width, height)
        if seen.any():  # the markers of `style` at the poses, no line
            ax.plot(uv[seen, 0], uv[seen, 1], style, ms=4, mec="black", mew=0.5, zorder=7)[0].set_linestyle("None")
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)


def show_scene(data_root: str | os.PathLike, split: str, token: str | None, out: str | os.PathLike) -> Path:
    """Write a PNG with the four cameras and the bird's-eye view (map, objects), the human and PDM-Closed
    trajectories drawn in both."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    loader = SceneLoader(data_root, split, SceneFilter(frame_interval=1))  # every window that has a metric cache
    if not loader.tokens:
        raise ValueError(f"split {split!r} under {data_root} has no scenes")
    token = token or loader.tokens[0]
    scene = loader.get_scene(token, camera_names=RENDERED_CAMERAS)
    cache = load_metric_cache(cache_path(data_root, scene.metadata.log_name, token))
    trajectories = {"human": (scene.get_future_trajectory().poses, "g-o")}
    if cache.pdm_closed_trajectory is not None:
        trajectories["PDM-Closed"] = (global_to_local(cache.pdm_closed_trajectory[5::5], cache.ego_state[:3]), "b--")
    fig = plt.figure(figsize=(16, 7.5))
    grid = fig.add_gridspec(2, 3, width_ratios=[1, 1, 1.05])
    for i, name in enumerate(RENDERED_CAMERAS):
        ax = fig.add_subplot(grid[i // 2, i % 2])
        camera = scene.current_frame.cameras[name]
        ax.imshow(camera.image)
        height, width = camera.image.shape[:2]
        draw_camera_trajectories(ax, CameraCalibration.from_camera(camera), width, height, trajectories)
        ax.set_title(name, fontsize=9)
        ax.axis("off")
    draw_bev(fig.add_subplot(grid[:, 2]), cache, trajectories=trajectories)
    cmd = ("left", "straight", "right", "unknown")[scene.current_frame.ego_status.command]
    speed = float(np.hypot(*scene.current_frame.ego_status.ego_velocity))
    fig.suptitle(f"{split} / {scene.metadata.log_name} / {token}   command {cmd}   speed {speed:.1f} m/s", fontsize=11)
    fig.tight_layout()
    try:
        out = atomic_savefig(fig, out, dpi=90)
    finally:
        plt.close(fig)
    return out
