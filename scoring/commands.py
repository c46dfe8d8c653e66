"""`drivever world`, `score`, `scene-filter` and `parity`: the stages that make and score NAVSIM-format data.

`world` lives here rather than in scenes/ because it finishes each metric cache with the scorer's PDM-Closed
reference and writes the split's challenging scene filter, both products of the scorer.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

from stages.argtypes import positive_int
from parallel import Parallel, add_parallel_arguments
from drivever.stage import Command
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP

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
    Command("score", "score trajectories of every scene of a split with PDMS (v1.1) or EPDMS (v2)",
            _score_arguments, ScoreOptions, score),
    Command("parity", "score golden scenes from the official NAVSIM code and compare, case by case",
            _parity_arguments, ParityOptions, _parity, _parity_options),
)
