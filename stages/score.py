"""`drivever score`: score every (filtered) scene of a split with PDMS (NAVSIM v1.1) or EPDMS (v2), one CSV row per
(token, candidate); the scoring itself is scoring/split_scoring.py."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from parallel import Parallel
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP
from stages.argtypes import positive_int
from stages.flags import flag
from stages.parallel_flags import parallel_flags
from stages.stage import Stage


@dataclass(frozen=True)
class ScoreOptions:
    """Score trajectories of every scene of a split with PDMS (v1.1) or EPDMS (v2): one CSV row per candidate."""

    data: Path = flag(help="data root with navsim_logs/ and metric_cache/")
    split: str = flag(help="split name")
    trajectories: str = flag(help="an .npz with `tokens` (S,) and `trajectories` (S, N, 8, 3), or a built-in agent: "
                                  "human, constant-velocity, pdm-closed")
    out: Path = flag(help="CSV with one row per (token, candidate)")
    metric: str = flag("pdms", "pdms = NAVSIM v1.1, epdms = NAVSIM v2", choices=("pdms", "epdms"))
    frame_interval: int = flag(1, "a scene every K frames, as NAVSIM's scene filter (navtrain and navtest use 1)",
                               parse=positive_int)
    scene_filter: str = flag(DEFAULT_SPEC, SPEC_HELP)
    parallel: Parallel = parallel_flags()
    quiet: bool = flag(False, "no progress bar", result=False)


def run(options: ScoreOptions) -> tuple[list[dict], dict]:
    """Score the split and write the CSV (resuming the logs a stopped run finished); (rows, summary)."""
    import shutil

    from scenes.scene_filters import resolve_scene_filter
    from scoring.split_scoring import parts_dir, score_split, summarise, write_csv

    o = options
    resolved = resolve_scene_filter(o.data, o.split, o.scene_filter)
    print(resolved.describe())
    rows = score_split(o.data, o.split, str(o.trajectories), o.metric, progress=not o.quiet,
                       frame_interval=o.frame_interval, parallel=o.parallel, scene_tokens=resolved.tokens,
                       resume_dir=parts_dir(o.out))
    write_csv(rows, o.out)
    shutil.rmtree(parts_dir(o.out), ignore_errors=True)
    return rows, summarise(rows)


def main(options: ScoreOptions) -> int:
    """Exit status 1 when no scene could be scored."""
    from scoring.split_scoring import format_summary

    rows, summary = run(options)
    print(format_summary(summary, options.metric))
    print(f"wrote {options.out} ({len(rows)} rows)")
    return 0 if summary["scenes"] > 0 else 1


STAGE = Stage("score", ScoreOptions, run, main)
