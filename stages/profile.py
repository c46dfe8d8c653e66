"""`drivever profile`: the per-stage latency report of an onnx_dir (profiling/profile.py), or with `--compare` two
onnx_dirs timed interleaved in one process (profiling/compare.py)."""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from profiling.stage_timers import STAGES
from stages.argtypes import ints
from stages.flags import flag
from stages.stage import Stage


def _stages(text: str) -> tuple[str, ...]:
    """argparse type: a comma-separated subset of STAGES."""
    vals = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in vals if s not in STAGES]
    if bad or not vals:
        raise argparse.ArgumentTypeError(f"unknown stages {bad or [text]}, expected some of {STAGES}")
    return vals


@dataclass(frozen=True)
class ProfileOptions:
    """Per-stage latency report (p50/p90/p99, plot, verdict against the budget)."""

    onnx: Path = flag(help="onnx_dir (FP32, plus INT8 if calibrated)")
    out: Path = flag(help="REPORT.md (a .png plot and a .json of raw timings beside it)")
    n: tuple[int, ...] = flag((1, 16, 64, 256), "candidate counts", parse=ints)
    threads: tuple[int, ...] = flag((2,), "intra-op thread counts (--compare uses the first)", parse=ints)
    rounds: int = flag(30, "timed calls per cell")
    max_seconds: float = flag(20.0, "time cap per cell; at least 3 rounds")
    stages: tuple[str, ...] = flag(STAGES, f"comma-separated subset of {','.join(STAGES)} (default all; the paper "
                                           "profile's end-to-end rows take minutes on a CPU)", parse=_stages)
    warmup: int | None = flag(None, "untimed calls per cell (default 2 for heavy stages, 5 else)")
    checkpoint: Path | None = flag(None, "the same weights as a checkpoint: adds torch eager")
    data: Path | None = flag(None, "take the camera JPEGs from this data root (with --split)")
    split: str | None = flag(None, "the split of --data")
    compare: Path | None = flag(None, "time this onnx_dir (old) against --onnx (new) interleaved in one process and "
                                      "write the ratio table (new / old p50 per stage, from four 1920x1080 JPEGs) to "
                                      "--out instead of the profile", metavar="OLD_DIR")
    log: Callable[[str], None] = flag(print, cli=False)  # progress lines

    def __post_init__(self) -> None:
        object.__setattr__(self, "n", tuple(self.n))
        object.__setattr__(self, "threads", tuple(self.threads))
        object.__setattr__(self, "stages", tuple(self.stages))
        if self.rounds < 1:
            raise ValueError(f"rounds must be >= 1, got {self.rounds}")
        if not self.n or min(self.n) < 1 or not self.threads or min(self.threads) < 1:
            raise ValueError(f"n {self.n} and threads {self.threads} must be non-empty positive integers")
        bad = [s for s in self.stages if s not in STAGES]
        if bad or not self.stages:
            raise ValueError(f"unknown stages {bad or list(self.stages)}, expected some of {STAGES}")


def run(options: ProfileOptions) -> dict[str, Any]:
    """The per-stage report, or with `compare` the interleaved ratio table; returns its data (also written)."""
    o = options
    if o.compare is not None:
        from profiling.compare import compare

        return compare(o.onnx, o.compare, o.out, threads=o.threads[0], rounds=o.rounds, n_values=o.n,
                       max_seconds=o.max_seconds * 2 * (3 + len(o.n)), log=o.log)
    from profiling.profile import profile

    return profile(o.onnx, o.out, n_values=o.n, threads=o.threads, rounds=o.rounds, checkpoint=o.checkpoint,
                   data=o.data, split=o.split, max_seconds=o.max_seconds, stages=o.stages, warmup=o.warmup,
                   log=o.log)


def main(options: ProfileOptions) -> int:
    r = run(options)
    if options.compare is not None:
        from profiling.compare import ratio_table

        print(ratio_table(r))
    return 0


STAGE = Stage("profile", ProfileOptions, run, main)
