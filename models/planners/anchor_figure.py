"""A picture of trajectory anchors (matplotlib, Agg): each anchor's poses in the bird's-eye view, the human
trajectories they were clustered from behind them."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from scenes.atomic import atomic_savefig


def plot_anchors(anchors: np.ndarray, counts: np.ndarray, out: str | os.PathLike, *, title: str,
                 humans: np.ndarray | None = None, max_humans: int = 2000) -> Path:
    """Write a PNG of anchors (K, 8, 2+) with their cluster sizes `counts` (K,), over up to `max_humans` of the
    human trajectories `humans` (S, 8, 2+) (an even subsample). x forward is up, y left is to the left."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    anchors = np.asarray(anchors)
    fig, ax = plt.subplots(figsize=(6.5, 7.5))
    try:
        if humans is not None and len(humans):
            keep = np.linspace(0, len(humans) - 1, min(len(humans), max_humans)).round().astype(int)
            for h in np.asarray(humans)[keep]:
                ax.plot(-h[:, 1], h[:, 0], color="0.8", lw=0.5, zorder=1)
        colours = plt.get_cmap("turbo")(np.linspace(0.05, 0.95, len(anchors)))
        for i, (a, c) in enumerate(zip(anchors, colours)):
            ax.plot(np.r_[0.0, -a[:, 1]], np.r_[0.0, a[:, 0]], "-o", color=c, ms=2.5, lw=1.5, zorder=2,
                    label=f"{i}: {int(counts[i])}")
        ax.plot([0], [0], "ks", ms=5, zorder=3)
        ax.set_aspect("equal")
        ax.set_xlabel("y [m] (left is left)")
        ax.set_ylabel("x forward [m]")
        ticks = ax.get_xticks()
        ax.set_xticks(ticks, [f"{-t:g}" for t in ticks])
        ax.set_title(title, fontsize=10)
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=7, title="anchor: scenes",
                  title_fontsize=7, frameon=False)
        fig.tight_layout()
        return atomic_savefig(fig, out, dpi=110)
    finally:
        plt.close(fig)
