"""Argparse wiring of `drivever dataset` and `drivever dataset-stats` (mounted by drivever/cli.py).

Defaults come from `DatasetConfig`, never repeated here.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from dataset.config import DatasetConfig
from drivever.argtypes import positive_int
from drivever.parallel import add_parallel_arguments, parallel_from_args
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP

_D = DatasetConfig()


def add_dataset_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Arguments of `drivever dataset`."""
    p.add_argument("--data", type=Path, help="data root with navsim_logs/, sensor_blobs/ and metric_cache/")
    p.add_argument("--split", help="split to build from, e.g. navtrain")
    p.add_argument("--out", required=True, type=Path, help="dataset folder (shards, manifest); resumed if it exists")
    p.add_argument("--n-candidates", type=positive_int, default=_D.n_candidates,
                   help=f"N_c: candidates retrieved and scored per scene (default {_D.n_candidates})")
    p.add_argument("--n-half", type=positive_int, default=_D.n_half,
                   help=f"N_half: sampled per side; N_d = 2 N_half + 1 rows per scene (default {_D.n_half})")
    p.add_argument("--state-clusters", type=positive_int, default=_D.state_clusters,
                   help=f"k-means clusters of (speed, acceleration) per command (default {_D.state_clusters})")
    p.add_argument("--primitives-per-cluster", type=int, default=_D.primitives_per_cluster,
                   help="reduce each state cluster to this many trajectory medoids (default 0: keep all)")
    p.add_argument("--frame-interval", type=int, default=_D.frame_interval,
                   help=f"a scene starts every this many frames (default {_D.frame_interval}, as NAVSIM navtrain; "
                        f"0 = non-overlapping windows)")
    p.add_argument("--include-same-log", dest="exclude_same_log", action="store_false",
                   help="also retrieve primitives from the scene's own log (by default they are excluded: with "
                        "overlapping scenes they are near-copies of the scene's human trajectory)")
    p.add_argument("--scene-filter", default=DEFAULT_SPEC, help=SPEC_HELP)
    p.add_argument("--seed", type=int, default=_D.seed, help=f"random seed (default {_D.seed})")
    p.add_argument("--metric", default=_D.metric, choices=("pdms-v1.1", "epdms-v2"),
                   help=f"scorer metric (default {_D.metric})")
    p.add_argument("--library", type=Path, default=None,
                   help="use this primitive library (e.g. the train split's) instead of building one from --split")
    p.add_argument("--shard", default="0/1",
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


def _config(args) -> DatasetConfig:
    scene_filter = ""
    if args.data is not None and args.split is not None:
        from scenes.scene_filters import resolve_scene_filter

        resolved = resolve_scene_filter(args.data, args.split, args.scene_filter)
        print(resolved.describe())
        scene_filter = str(resolved.path.resolve()) if resolved.path is not None else ""
    return DatasetConfig(n_candidates=args.n_candidates, n_half=args.n_half, state_clusters=args.state_clusters,
                         primitives_per_cluster=args.primitives_per_cluster, seed=args.seed, metric=args.metric,
                         frame_interval=args.frame_interval, exclude_same_log=args.exclude_same_log,
                         scene_filter_file=scene_filter)


def main_dataset(args: argparse.Namespace) -> int:
    from dataset.build import build_dataset, export_candidates, merge_datasets
    from dataset.stats import dataset_stats, format_stats

    progress = not args.quiet
    if args.merge:
        merge_datasets(args.merge, args.out, progress=progress)
        print(format_stats(dataset_stats(args.out)))
        return 0
    if args.data is None or args.split is None:
        raise ValueError("--data and --split are required (except with --merge)")
    cfg = _config(args)
    if args.export_candidates is not None:
        path = export_candidates(args.data, args.split, args.export_candidates, cfg, library=args.library,
                                 progress=progress, parallel=parallel_from_args(args))
        print(f"wrote {path}; score it with `drivever score --trajectories {path}` and pass the CSV back with "
              f"--scores-csv and --candidates {path}")
        return 0
    r = build_dataset(args.data, args.split, args.out, cfg, library=args.library, parallel=parallel_from_args(args),
                      shard=args.shard, scores_csv=args.scores_csv, candidates=args.candidates,
                      human_scores_csv=args.human_scores_csv, human_threshold=args.human_threshold,
                      progress=progress)
    print(f"built {len(r.logs_built)} logs, {len(r.logs_skipped)} already done, in {r.seconds.get('total', 0):.1f} s")
    if not r.complete:
        print(f"{len(r.logs_missing)} of {r.logs_total} logs are still missing (other --shard parts); the manifest "
              f"is written when the last part finishes")
        return 0
    print(format_stats(dataset_stats(args.out)))
    return 0


def main_dataset_stats(args: argparse.Namespace) -> int:
    from scenes.atomic import write_json
    from dataset.stats import dataset_stats, format_stats

    st = dataset_stats(args.dataset)
    print(format_stats(st))
    if args.json is not None:
        write_json(args.json, st)
        print(f"wrote {args.json}")
    return 0
