"""`drivever world`, `score`, `scene-filter` and `parity`: the stages that make and score NAVSIM-format data.

`world` lives here rather than in scenes/ because it finishes each metric cache with the scorer's PDM-Closed
reference and writes the split's challenging scene filter, both products of the scorer.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

from drivever.argtypes import image_size_wh, positive_int
from drivever.parallel import Parallel, add_parallel_arguments
from drivever.stage import Command
from scenes.scene_filters import DEFAULT_SPEC, RULE_NAMES, SPEC_HELP
from scoring.scene_filter import ChallengingRule

# ------------------------------------------------------------------------------------------------ world


@dataclass(frozen=True)
class WorldOptions:
    """A synthetic split in the NAVSIM format: logs, camera JPEGs, metric caches (and its scene filter)."""

    out: Path
    split: str
    logs: int
    seed: int = 0  # the same seed writes the same bytes
    image_size: tuple[int, int] = (640, 360)  # (W, H) [px] of each camera
    tiny: bool = False  # WorldConfig.tiny(): 15-16 frames per log (tests and the small benchmark)
    scene_filter: bool = True  # write scene_filters/SPLIT/challenging.json
    parallel: Parallel = field(default_factory=Parallel)
    quiet: bool = False


def build_world(options: WorldOptions) -> dict:
    """Generate the split (resumable per log), write its summary and its challenging filter; returns the summary."""
    from scenes.atomic import write_json
    from scenes.world.generate import WorldConfig, generate_split
    from scoring.pdm_closed import add_pdm_closed_reference

    summary = generate_split(options.out, options.split, num_logs=options.logs, seed=options.seed,
                             image_size=options.image_size, progress=not options.quiet,
                             finalize_cache=add_pdm_closed_reference, parallel=options.parallel,
                             config=WorldConfig.tiny() if options.tiny else WorldConfig())
    write_json(Path(options.out) / f"world_summary_{options.split}.json", _jsonable(summary))
    if options.scene_filter:
        out, _ = write_filter(Path(options.out), options.split, ChallengingRule(), options.parallel,
                              not options.quiet)
        summary["scene_filter"] = str(out)
    return summary


def _jsonable(obj):
    import json

    return json.loads(json.dumps(obj, sort_keys=True, default=str))


def _world_arguments(p: argparse.ArgumentParser) -> None:
    w, h = WorldOptions.image_size
    p.add_argument("--out", required=True, type=Path, help="data root; gets navsim_logs/, sensor_blobs/, metric_cache/, maps/")
    p.add_argument("--split", required=True, help="split name, e.g. navtrain or navtest")
    p.add_argument("--logs", required=True, type=positive_int, help="number of logs (episodes) to simulate")
    p.add_argument("--seed", type=int, default=WorldOptions.seed,
                   help=f"random seed; the same seed writes the same bytes (default {WorldOptions.seed})")
    p.add_argument("--image-size", type=image_size_wh, default=WorldOptions.image_size,
                   help=f"camera image WxH (default {w}x{h})")
    p.add_argument("--tiny", action="store_true", help="15-16 frames per log instead of a full episode (tests)")
    add_parallel_arguments(p)
    p.add_argument("--no-scene-filter", action="store_true",
                   help="do not write the split's challenging scene filter (scene_filters/SPLIT/challenging.json)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _world_options(args: argparse.Namespace) -> WorldOptions:
    from drivever.stage import options_from_args

    return options_from_args(WorldOptions, argparse.Namespace(**vars(args), scene_filter=not args.no_scene_filter))


def _world(options: WorldOptions) -> int:
    summary = build_world(options)
    for k, v in summary.items():
        if k not in ("logs", "scene_filter"):
            print(f"{k}: {v}")
    print(f"wrote {Path(options.out) / f'world_summary_{options.split}.json'} (per-log details)")
    if "scene_filter" in summary:
        print(f"wrote {summary['scene_filter']}")
    return 0


# ------------------------------------------------------------------------------------------------ score


@dataclass(frozen=True)
class ScoreOptions:
    """Score every (filtered) scene of a split with PDMS (v1.1) or EPDMS (v2): one CSV row per candidate."""

    data: Path
    split: str
    trajectories: str  # a plans .npz, or a built-in agent (human, constant-velocity, pdm-closed)
    out: Path
    metric: str = "pdms"
    frame_interval: int = 1
    scene_filter: str = DEFAULT_SPEC
    parallel: Parallel = field(default_factory=Parallel)
    quiet: bool = False


def score(options: ScoreOptions) -> int:
    from scoring.split_scoring import score_split_command

    return score_split_command(options.data, options.split, options.trajectories, options.metric, options.out,
                               parallel=options.parallel, progress=not options.quiet,
                               frame_interval=options.frame_interval, scene_filter=options.scene_filter)


def _score_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, type=Path, help="data root with navsim_logs/ and metric_cache/")
    p.add_argument("--split", required=True, help="split name")
    p.add_argument("--trajectories", required=True,
                   help="an .npz with `tokens` (S,) and `trajectories` (S, N, 8, 3), or a built-in agent: "
                        "human, constant-velocity, pdm-closed")
    p.add_argument("--metric", choices=("pdms", "epdms"), default=ScoreOptions.metric,
                   help="pdms = NAVSIM v1.1, epdms = NAVSIM v2")
    p.add_argument("--out", required=True, type=Path, help="CSV with one row per (token, candidate)")
    p.add_argument("--frame-interval", type=positive_int, default=ScoreOptions.frame_interval,
                   help="a scene every K frames, as NAVSIM's scene filter (navtrain/navtest: 1, the default)")
    p.add_argument("--scene-filter", default=ScoreOptions.scene_filter, help=SPEC_HELP)
    add_parallel_arguments(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")


# ------------------------------------------------------------------------------------------------ scene-filter


@dataclass(frozen=True)
class SceneFilterOptions:
    """A split's challenging scenes, NAVSIM-style: DATA/scene_filters/SPLIT/RULE.json."""

    data: Path
    split: str
    rule: str = "challenging"
    cv_max: float = ChallengingRule.cv_max
    human_min: float = ChallengingRule.human_min
    out: Path | None = None  # default DATA/scene_filters/SPLIT/RULE.json
    parallel: Parallel = field(default_factory=Parallel)
    quiet: bool = False


def scene_filter(options: SceneFilterOptions) -> tuple[Path, int]:
    """Compute, write and print the filter; (file, kept scenes)."""
    from scoring.scene_filter import make_rule

    rule = make_rule(options.rule, cv_max=options.cv_max, human_min=options.human_min)
    return write_filter(options.data, options.split, rule, options.parallel, not options.quiet, options.out)


def write_filter(data_root: Path, split: str, rule: ChallengingRule, parallel, progress: bool,
                 out: Path | None = None) -> tuple[Path, int]:
    """Compute, write (default DATA/scene_filters/SPLIT/RULE.json) and print a split's scene filter; (path, kept)."""
    from scenes.scene_filters import filter_path, write_scene_filter
    from scoring.scene_filter import compute_scene_filter, format_keep_table

    document = compute_scene_filter(data_root, split, rule, parallel=parallel, progress=progress)
    out = write_scene_filter(out or filter_path(data_root, split, rule.name), document)
    print(format_keep_table(document))
    return out, len(document["tokens"])


def _scene_filter(options: SceneFilterOptions) -> int:
    out, kept = scene_filter(options)
    print(f"wrote {out}")
    return 0 if kept else 1


def _scene_filter_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, type=Path, help="data root with navsim_logs/ and metric_cache/")
    p.add_argument("--split", required=True, help="split name")
    p.add_argument("--rule", default=SceneFilterOptions.rule, choices=RULE_NAMES,
                   help="challenging: drop scenes constant velocity solves and scenes whose human fails")
    p.add_argument("--cv-max", type=float, default=SceneFilterOptions.cv_max,
                   help=f"drop scenes where constant velocity reaches this PDMS (default {SceneFilterOptions.cv_max})")
    p.add_argument("--human-min", type=float, default=SceneFilterOptions.human_min,
                   help=f"drop scenes where the human scores below this PDMS (default {SceneFilterOptions.human_min})")
    p.add_argument("--out", type=Path, default=SceneFilterOptions.out,
                   help="filter file (default DATA/scene_filters/SPLIT/RULE.json)")
    add_parallel_arguments(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")


# ------------------------------------------------------------------------------------------------ parity


@dataclass(frozen=True)
class ParityOptions:
    """Score golden scenes (or a real NAVSIM cache) and compare with the official NAVSIM results, case by case."""

    golden: tuple[Path, ...] = ()
    cache: Path | None = None
    plans: Path | None = None
    official: tuple[str, ...] = ()
    out: Path | None = None


def parity(options: ParityOptions):
    """The ParityReport (`.ok`, `.to_text()`, `.to_markdown()`); also written to `options.out` when given."""
    from scenes.atomic import atomic_write_bytes
    from scoring.parity import ParityReport, run_cache_parity, run_parity

    if not options.golden and not options.cache:
        raise ValueError("give --golden DIR..., or --cache DIR --plans FILE --official CSV...")
    if options.cache and not (options.plans and options.official):
        raise ValueError("--cache needs --plans (the candidates) and --official (the official score CSVs)")
    report = run_parity(*options.golden) if options.golden else ParityReport()
    if options.cache:
        report = run_cache_parity(options.cache, options.plans, list(options.official), report)
    if options.out:
        text = report.to_markdown(command=" ".join(["drivever", "parity"] + sys.argv[2:]))
        atomic_write_bytes(options.out, text.encode())
    return report


def _parity(options: ParityOptions) -> int:
    report = parity(options)
    print(report.to_text())
    if options.out:
        print(f"wrote {options.out}")
    return 0 if report.ok else 1


def _parity_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--golden", nargs="+", type=Path, default=list(ParityOptions.golden),
                   help="golden folder(s), e.g. ../shared/golden/pdms-v1.1")
    p.add_argument("--cache", type=Path, default=ParityOptions.cache,
                   help="a NAVSIM v1.1 metric cache folder to score (read in place, nothing written)")
    p.add_argument("--plans", type=Path, default=ParityOptions.plans,
                   help="with --cache: candidates .npz (`tokens`, `trajectories` (S, N, 8, 3), optional `names`)")
    p.add_argument("--official", nargs="+", default=list(ParityOptions.official),
                   help="with --cache: official run_pdm_score CSVs, one per candidate: scores_<NAME>.csv or NAME=FILE")
    p.add_argument("--out", type=Path, default=ParityOptions.out, help="write the Markdown parity report here")


def _parity_options(args: argparse.Namespace) -> ParityOptions:
    return ParityOptions(golden=tuple(args.golden), cache=args.cache, plans=args.plans,
                         official=tuple(args.official), out=args.out)


COMMANDS = (
    Command("world", "write a synthetic split in the NAVSIM format (logs, camera JPEGs, metric cache, scene filter)",
            _world_arguments, WorldOptions, _world, _world_options),
    Command("score", "score trajectories of every scene of a split with PDMS (v1.1) or EPDMS (v2)",
            _score_arguments, ScoreOptions, score),
    Command("scene-filter", "keep a split's challenging scenes (NAVSIM-style filtered split): writes "
            "DATA/scene_filters/SPLIT/RULE.json", _scene_filter_arguments, SceneFilterOptions, _scene_filter),
    Command("parity", "score golden scenes from the official NAVSIM code and compare, case by case",
            _parity_arguments, ParityOptions, _parity, _parity_options),
)
