"""Figures of the benchmark (matplotlib, Agg): qualitative BEV + front camera, and the gain-versus-threshold plot."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from evaluation.tables import PLANNER_LABEL
from scenes.plotting import pyplot, save_figure

_COLOURS = {"constant-velocity": "#7f7f7f", "ego-mlp": "#1f77b4", "mini-drivor": "#2ca02c",
            "pdm-closed": "#9467bd", "human": "#d62728"}


def sweep_plot(out, thresholds, threshold_ci: dict, alphas, alpha_ci: dict, default_threshold: float,
               default_alpha: float) -> Path:
    """PDMS gain [points] versus the gate threshold (left) and the step alpha (right), one line per planner,
    95% bootstrap intervals as error bars."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, xs, ci, label, default in ((axes[0], thresholds, threshold_ci, "gate threshold p_th", default_threshold),
                                       (axes[1], alphas, alpha_ci, "step alpha", default_alpha)):
        n = max(len(ci), 1)
        for j, (name, ivs) in enumerate(ci.items()):
            x = np.asarray(xs, float) + (j - (n - 1) / 2) * 0.006 * (max(xs) - min(xs) if len(xs) > 1 else 1)
            m = np.array([100 * iv.mean for iv in ivs])
            lo = np.array([100 * (iv.mean - iv.low) for iv in ivs])
            hi = np.array([100 * (iv.high - iv.mean) for iv in ivs])
            ax.errorbar(x, m, yerr=[lo, hi], marker="o", ms=4, capsize=3, lw=1.4, color=_COLOURS.get(name),
                        label=PLANNER_LABEL.get(name, name))
        ax.axhline(0, color="k", lw=0.8)
        ax.axvline(default, color="#999999", lw=0.8, ls="--")
        ax.set_xlabel(label + f" (dashed: default {default:g})")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("Δ PDMS vs. original [points]")
    axes[0].legend(fontsize=8)
    fig.suptitle("DriveVer: PDMS gain versus gate threshold and step (navtest, 95% paired bootstrap CI)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out)


def qualitative_figure(out, data_root, split: str, token: str, initial: np.ndarray, refined: np.ndarray,
                       title: str) -> Path:
    """Front camera beside the bird's-eye view: initial (red), refined (blue) and human (green) trajectories."""
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader
    from scenes.metric_cache import cache_path, load_metric_cache
    from scenes.visualize import draw_bev

    plt = pyplot()
    loader = SceneLoader(data_root, split, SceneFilter(frame_interval=1))
    scene = loader.get_scene(token, camera_names=("CAM_F0",))
    cache = load_metric_cache(cache_path(data_root, scene.metadata.log_name, token))
    human = scene.get_future_trajectory().poses
    fig = plt.figure(figsize=(12, 5))
    grid = fig.add_gridspec(1, 2, width_ratios=[1.6, 1])
    ax = fig.add_subplot(grid[0, 0])
    ax.imshow(scene.current_frame.cameras["CAM_F0"].image)
    ax.set_title("CAM_F0", fontsize=9)
    ax.axis("off")
    bev = fig.add_subplot(grid[0, 1])
    reach = float(np.max(np.abs(np.vstack([initial[:, :2], refined[:, :2], human[:, :2]])), initial=10.0))
    draw_bev(bev, cache, radius=min(50.0, max(15.0, 0.8 * reach + 8.0)),
             trajectories={"initial": (initial, "r-o"), "refined": (refined, "b-o"), "human": (human, "g-o")})
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out)
