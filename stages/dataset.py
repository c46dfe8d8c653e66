"""`drivever dataset`: build (or resume, or merge) the condition-driven verification dataset of a split (the builder:
dataset/build.py; the sampling defaults: `DatasetConfig`, dataset/config.py)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from dataset.config import DatasetConfig
from parallel import Parallel
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP
from scoring.config import METRICS
from stages.argtypes import positive_int
from stages.flags import Flag, flag, nested
from stages.parallel_flags import parallel_flags
from stages.stage import Stage

if TYPE_CHECKING:
    from dataset.build import BuildResult


def _config_flags():
    """The `config: DatasetConfig` field: every sampling field a flag of its own name (`exclude_same_log`:
    --include-same-log); `scene_filter_file` is set by the stage from the resolved --scene-filter."""
    return nested(
        DatasetConfig, skip=("scene_filter_file",),
        n_candidates=Flag("N_c: candidates retrieved and scored per scene", parse=positive_int),
        n_half=Flag("N_half: sampled per side; N_d = 2 N_half + 1 rows per scene", parse=positive_int),
        split_threshold=Flag("PDMS at or above this is the high side of the sampling, below it the low side "
                             "(0..1 scale)"),
        state_clusters=Flag("k-means clusters of (speed, acceleration) per command", parse=positive_int),
        primitives_per_cluster=Flag("reduce each state cluster to this many trajectory medoids (0: keep all)"),
        kmeans_n_init=Flag("k-means restarts (scikit-learn n_init)", parse=positive_int),
        seed=Flag("random seed (k-means and every scene's sampling)"),
        metric=Flag("scorer metric", choices=METRICS),
        direction_eps=Flag("a candidate closer than this to the human trajectory (L2 over its poses) has no "
                           "direction target u_gt (masked out)"),
        frame_interval=Flag("a scene starts every this many frames (NAVSIM navtrain: 1; 0 = non-overlapping "
                            "windows)"),
        exclude_same_log=Flag("also retrieve primitives from the scene's own log (by default they are excluded: "
                              "with overlapping scenes they are near-copies of the scene's human trajectory)",
                              name="--include-same-log"),
        n_perturbed=Flag("add this many perturbed copies of the human trajectory (re-timed x0.5-1.5, bent up to 2 m "
                         "at 4 s) to each scene's retrieved candidates before the balanced sampling: near-human "
                         "mistakes and small corrections (0: the paper's retrieval only)"),
    )


@dataclass(frozen=True)
class DatasetOptions:
    """Build the condition-driven verification dataset (candidates, scores, labels).

    The sampling options are `DatasetConfig`'s; --export-candidates only writes the candidates for an external
    scorer; --scores-csv with --candidates reads its scores back; --merge merges --shard builds made elsewhere.
    """

    out: Path = flag(help="dataset folder (shards, manifest); resumed if it exists")
    data: Path | None = flag(None, "data root with navsim_logs/, sensor_blobs/ and metric_cache/")
    split: str | None = flag(None, "split to build from, e.g. navtrain")
    config: DatasetConfig = _config_flags()
    scene_filter: str = flag(DEFAULT_SPEC, SPEC_HELP)
    library: Path | None = flag(None, "use this primitive library (e.g. the train split's) instead of building one "
                                      "from --split")
    shard: str = flag("0/1", "build part i of n (0-based, logs with index %% n == i); the last part writes the "
                             "manifest", metavar="I/N")
    scores_csv: Path | None = flag(None, "per-(token, candidate) CSV from `drivever score` of an --export-candidates "
                                         "file")
    candidates: Path | None = flag(None, "the exported candidates file the CSV scored")
    export_candidates: Path | None = flag(None, "only write every scene's retrieved candidates (+ human) to this .npz "
                                                "for an external scorer")
    human_scores_csv: Path | None = flag(None, "official NAVSIM CSV of the human agent: its mean PDMS is the label "
                                               "threshold")
    human_threshold: float | None = flag(None, "label threshold on the 0..1 PDMS scale (default: mean human PDMS of "
                                               "the split)")
    merge: tuple[Path, ...] | None = flag(None, "merge --shard builds made in these folders into --out (no "
                                                "building)")
    quiet: bool = flag(False, "no progress bars", result=False)
    parallel: Parallel = parallel_flags()

    def __post_init__(self) -> None:
        if self.config.scene_filter_file:
            raise ValueError(f"config.scene_filter_file is set from scene_filter (--scene-filter); got "
                             f"{self.config.scene_filter_file!r}: give it as scene_filter instead")


def _config(o: DatasetOptions) -> DatasetConfig:
    """The build's config: the options' one with the scene-filter file the --scene-filter spec resolves to."""
    from scenes.scene_filters import resolve_scene_filter

    resolved = resolve_scene_filter(o.data, o.split, o.scene_filter)
    print(resolved.describe())
    path = str(resolved.path.resolve()) if resolved.path is not None else ""
    return dataclasses.replace(o.config, scene_filter_file=path)


def run(options: DatasetOptions) -> BuildResult | Path | dict:
    """Merge (the merged manifest), export the candidates (the .npz written) or build / resume (the BuildResult),
    as the options say."""
    from dataset import build
    from dataset.finalize import merge_datasets

    o = options
    if o.merge:
        return merge_datasets(list(o.merge), o.out, progress=not o.quiet)
    if o.data is None or o.split is None:
        raise ValueError("--data and --split are required (except with --merge)")
    cfg = _config(o)
    if o.export_candidates is not None:
        return build.export_candidates(o.data, o.split, o.export_candidates, cfg, library=o.library,
                                       progress=not o.quiet, parallel=o.parallel)
    return build.build_dataset(o.data, o.split, o.out, cfg, library=o.library, parallel=o.parallel, shard=o.shard,
                               scores_csv=o.scores_csv, candidates=o.candidates,
                               human_scores_csv=o.human_scores_csv, human_threshold=o.human_threshold,
                               progress=not o.quiet)


def main(options: DatasetOptions) -> int:
    """Run, then what is left to do (other shards, scoring the export) or the finished dataset's statistics."""
    from dataset.build import BuildResult
    from dataset.stats import dataset_stats, format_stats

    result = run(options)
    if isinstance(result, Path):
        print(f"wrote {result}; score it with `drivever score --trajectories {result}` and pass the CSV back with "
              f"--scores-csv and --candidates {result}")
        return 0
    if isinstance(result, BuildResult):
        r = result
        print(f"built {len(r.logs_built)} logs, {len(r.logs_skipped)} already done, in "
              f"{r.seconds.get('total', 0):.1f} s")
        if not r.complete:
            print(f"{len(r.logs_missing)} of {r.logs_total} logs are still missing (other --shard parts); the "
                  f"manifest is written when the last part finishes")
            return 0
    print(format_stats(dataset_stats(options.out)))
    return 0


STAGE = Stage("dataset", DatasetOptions, run, main)
