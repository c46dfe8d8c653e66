"""The dataset stages `build_dataset(DatasetOptions)` and `dataset_stats(DatasetStatsOptions)`, and their commands
`drivever dataset` / `drivever dataset-stats` (`COMMANDS`, mounted by drivever/cli.py).

The parsers only fill the options; defaults come from `DatasetConfig` / the options, never repeated here.
The builders (dataset.build, dataset.stats) are imported when a stage runs.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

from dataset.config import DatasetConfig
from stages.argtypes import positive_int
from parallel import Parallel, add_parallel_arguments
from drivever.stage import Command
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP

_D = DatasetConfig()  # the sampling defaults


@dataclass(frozen=True)
class DatasetOptions:
    """`build_dataset`: build (or resume, or merge) the verification dataset `out` of `split` of `data`.

    The sampling fields are DatasetConfig's; `export_candidates` only writes the candidates for an external
    scorer; `scores_csv` + `candidates` read its scores back; `merge` merges --shard builds made elsewhere.
    """

    out: Path
    data: Path | None = None
    split: str | None = None
    n_candidates: int = _D.n_candidates
    n_half: int = _D.n_half
    state_clusters: int = _D.state_clusters
    primitives_per_cluster: int = _D.primitives_per_cluster
    frame_interval: int = _D.frame_interval
    exclude_same_log: bool = _D.exclude_same_log
    n_perturbed: int = _D.n_perturbed
    scene_filter: str = DEFAULT_SPEC
    seed: int = _D.seed
    metric: str = _D.metric
    library: Path | None = None
    shard: str = "0/1"
    scores_csv: Path | None = None
    candidates: Path | None = None
    export_candidates: Path | None = None
    human_scores_csv: Path | None = None
    human_threshold: float | None = None
    merge: tuple[Path, ...] | None = None
    quiet: bool = False
    parallel: Parallel = field(default_factory=Parallel)


@dataclass(frozen=True)
class DatasetStatsOptions:
    """`dataset_stats`: print (and optionally write as JSON) the statistics of the dataset folder `dataset`."""

    dataset: Path
    json: Path | None = None


def add_dataset_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Arguments of `drivever dataset`."""
    d = DatasetOptions
    p.add_argument("--data", type=Path, help="data root with navsim_logs/, sensor_blobs/ and metric_cache/")
    p.add_argument("--split", help="split to build from, e.g. navtrain")
    p.add_argument("--out", required=True, type=Path, help="dataset folder (shards, manifest); resumed if it exists")
    p.add_argument("--n-candidates", type=positive_int, default=d.n_candidates,
                   help=f"N_c: candidates retrieved and scored per scene (default {d.n_candidates})")
    p.add_argument("--n-half", type=positive_int, default=d.n_half,
                   help=f"N_half: sampled per side; N_d = 2 N_half + 1 rows per scene (default {d.n_half})")
    p.add_argument("--state-clusters", type=positive_int, default=d.state_clusters,
                   help=f"k-means clusters of (speed, acceleration) per command (default {d.state_clusters})")
    p.add_argument("--primitives-per-cluster", type=int, default=d.primitives_per_cluster,
                   help="reduce each state cluster to this many trajectory medoids (default 0: keep all)")
    p.add_argument("--frame-interval", type=int, default=d.frame_interval,
                   help=f"a scene starts every this many frames (default {d.frame_interval}, as NAVSIM navtrain; "
                        f"0 = non-overlapping windows)")
    p.add_argument("--include-same-log", dest="exclude_same_log", action="store_false",
                   help="also retrieve primitives from the scene's own log (by default they are excluded: with "
                        "overlapping scenes they are near-copies of the scene's human trajectory)")
    p.add_argument("--n-perturbed", type=int, default=d.n_perturbed,
                   help="add this many perturbed copies of the human trajectory (re-timed x0.5-1.5, bent up to 2 m "
                        "at 4 s) to each scene's retrieved candidates before the balanced sampling: near-human "
                        f"mistakes and small corrections (default {d.n_perturbed}: the paper's retrieval only)")
    p.add_argument("--scene-filter", default=d.scene_filter, help=SPEC_HELP)
    p.add_argument("--seed", type=int, default=d.seed,
                   help=f"random seed (default {d.seed})")
    p.add_argument("--metric", default=d.metric, choices=("pdms-v1.1", "epdms-v2"),
                   help=f"scorer metric (default {d.metric})")
    p.add_argument("--library", type=Path, default=d.library,
                   help="use this primitive library (e.g. the train split's) instead of building one from --split")
    p.add_argument("--shard", default=d.shard,
                   help="build part i of n (0-based, logs with index %% n == i); the last part writes the manifest")
    p.add_argument("--scores-csv", type=Path, default=None,
                   help="per-(token, candidate) CSV from `drivever score` of an --export-candidates file")
    p.add_argument("--candidates", type=Path, default=None, help="the exported candidates file the CSV scored")
    p.add_argument("--export-candidates", type=Path, default=None,
                   help="only write every scene's retrieved candidates (+ human) to this .npz for an external scorer")
    p.add_argument("--human-scores-csv", type=Path, default=None,
                   help="official NAVSIM CSV of the human agent: its mean PDMS is the label threshold")
    p.add_argument("--human-threshold", type=float, default=None,
                   help="label threshold on the 0..1 PDMS scale (default: mean human PDMS of the split)")
    p.add_argument("--merge", type=Path, nargs="+", default=None,
                   help="merge --shard builds made in these folders into --out (no building)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_parallel_arguments(p)
    return p


def add_stats_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Arguments of `drivever dataset-stats`."""
    p.add_argument("dataset", type=Path, help="dataset folder written by `drivever dataset`")
    p.add_argument("--json", type=Path, default=None, help="also write the statistics as JSON here")
    return p


def _config(o: DatasetOptions) -> DatasetConfig:
    scene_filter = ""
    if o.data is not None and o.split is not None:
        from scenes.scene_filters import resolve_scene_filter

        resolved = resolve_scene_filter(o.data, o.split, o.scene_filter)
        print(resolved.describe())
        scene_filter = str(resolved.path.resolve()) if resolved.path is not None else ""
    return DatasetConfig(n_candidates=o.n_candidates, n_half=o.n_half, state_clusters=o.state_clusters,
                         primitives_per_cluster=o.primitives_per_cluster, seed=o.seed, metric=o.metric,
                         frame_interval=o.frame_interval, exclude_same_log=o.exclude_same_log,
                         scene_filter_file=scene_filter, n_perturbed=o.n_perturbed)


def build_dataset(options: DatasetOptions) -> int:
    """Build, resume, merge or export candidates as `options` say; print the statistics once complete."""
    from dataset import build
    from dataset.finalize import merge_datasets
    from dataset.stats import dataset_stats as stats_of, format_stats

    o = options
    progress = not o.quiet
    if o.merge:
        merge_datasets(list(o.merge), o.out, progress=progress)
        print(format_stats(stats_of(o.out)))
        return 0
    if o.data is None or o.split is None:
        raise ValueError("--data and --split are required (except with --merge)")
    cfg = _config(o)
    if o.export_candidates is not None:
        path = build.export_candidates(o.data, o.split, o.export_candidates, cfg, library=o.library,
                                       progress=progress, parallel=o.parallel)
        print(f"wrote {path}; score it with `drivever score --trajectories {path}` and pass the CSV back with "
              f"--scores-csv and --candidates {path}")
        return 0
    r = build.build_dataset(o.data, o.split, o.out, cfg, library=o.library, parallel=o.parallel, shard=o.shard,
                            scores_csv=o.scores_csv, candidates=o.candidates, human_scores_csv=o.human_scores_csv,
                            human_threshold=o.human_threshold, progress=progress)
    print(f"built {len(r.logs_built)} logs, {len(r.logs_skipped)} already done, in {r.seconds.get('total', 0):.1f} s")
    if not r.complete:
        print(f"{len(r.logs_missing)} of {r.logs_total} logs are still missing (other --shard parts); the manifest "
              f"is written when the last part finishes")
        return 0
    print(format_stats(stats_of(o.out)))
    return 0


def dataset_stats(options: DatasetStatsOptions) -> dict:
    """Print a dataset's statistics (and write them to `options.json`); returns them."""
    from scenes.atomic import write_json
    from dataset.stats import dataset_stats as stats_of, format_stats

    st = stats_of(options.dataset)
    print(format_stats(st))
    if options.json is not None:
        write_json(options.json, st)
        print(f"wrote {options.json}")
    return st


COMMAND_DATASET = Command("dataset", "build the condition-driven verification dataset (candidates, scores, labels)",
                          add_dataset_arguments, DatasetOptions, build_dataset)
COMMAND_DATASET_STATS = Command("dataset-stats", "class balance, score histograms, per-command counts, fill rate",
                                add_stats_arguments, DatasetStatsOptions, lambda o: bool(dataset_stats(o)) and 0)
COMMANDS: tuple[Command, ...] = (COMMAND_DATASET, COMMAND_DATASET_STATS)

# `main_<cmd>(args) -> exit status`, as evaluation/pipeline.py and the tests call them
main_dataset, main_dataset_stats = COMMANDS
