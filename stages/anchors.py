"""`drivever anchors`: the k-means trajectory anchors of a split's human futures (what mini-diffusion denoises),
and a picture of them (the library: models/planners/anchors.py, models/planners/anchor_figure.py)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from scenes.scene_filters import ALL, SPEC_HELP
from stages.argtypes import positive_int
from stages.flags import flag
from stages.stage import Stage


@dataclass(frozen=True)
class AnchorsOptions:
    """Cluster a split's human trajectories into K anchors (k-means of their 8 positions): ANCHORS.npz (+ .png)."""

    data: Path = flag(help="data root with navsim_logs/")
    out: Path = flag(help="the anchors file to write (ANCHORS.npz: `anchors` (K, 8, 3), `counts` (K,))")
    split: str = flag("navtrain", "split whose human trajectories are clustered")
    k: int = flag(20, "number of anchors (DiffusionDrive: 20)", parse=positive_int)
    seed: int = flag(0, "k-means random_state; the same seed and data give the same anchors")
    n_init: int = flag(10, "k-means restarts (the best inertia is kept)", parse=positive_int)
    frame_interval: int = flag(1, "a scene every K frames", parse=positive_int)
    # every scene by default, not `auto` (the challenging filter) as the other split-reading stages: on 8 held-out
    # navtrain logs of the quickstart-size world, mini-diffusion (30 epochs) on anchors of every scene of the other
    # logs scored 76.7 top-mode PDMS, on anchors of their challenging scenes 65.1 (63.6 vs 51.6 with DiffusionDrive's
    # offsets from the noisy positions)
    scene_filter: str = flag(ALL, f"{SPEC_HELP} (default all: DiffusionDrive clusters every navtrain trajectory)")
    picture: bool = flag(True, "also draw the anchors over the human trajectories: ANCHORS.png beside ANCHORS.npz")
    quiet: bool = flag(False, "no progress bar")


def run(options: AnchorsOptions) -> dict:
    """Load the split's human futures, cluster them, write the anchors (and their picture); returns a summary."""
    from models.planners.anchor_figure import plot_anchors
    from models.planners.anchors import kmeans_anchors, write_anchors
    from models.planners.data import load_planner_data
    from scenes.scene_filters import resolve_scene_filter

    o = options
    scenes = resolve_scene_filter(o.data, o.split, o.scene_filter)
    humans = load_planner_data(o.data, o.split, frame_interval=o.frame_interval, progress=not o.quiet,
                               scene_tokens=scenes.tokens).target.numpy()
    anchors = kmeans_anchors(humans, o.k, seed=o.seed, n_init=o.n_init)
    out = write_anchors(o.out, anchors, data=str(o.data), split=o.split, scene_filter=scenes.name,
                        frame_interval=o.frame_interval)
    summary = {"anchors": str(out), "k": anchors.k, "scenes": len(humans), "scene_filter": scenes.describe(),
               "counts": anchors.counts.tolist(), "inertia": anchors.meta["inertia"]}
    if o.picture:
        title = f"{anchors.k} anchors of {len(humans)} {o.split} human trajectories (k-means, seed {o.seed})"
        summary["picture"] = str(plot_anchors(anchors.anchors, anchors.counts, Path(o.out).with_suffix(".png"),
                                              title=title, humans=humans))
    return summary


def main(options: AnchorsOptions) -> int:
    s = run(options)
    print(s["scene_filter"])
    print(f"wrote {s['anchors']}: {s['k']} anchors of {s['scenes']} human trajectories (inertia "
          f"{s['inertia']:.1f} m^2; scenes per anchor {s['counts']})")
    if "picture" in s:
        print(f"wrote {s['picture']}")
    return 0


STAGE = Stage("anchors", AnchorsOptions, run, main)
