"""`drivever calibrate` and `drivever profile`: their options dataclasses, stage functions and `COMMANDS`.

    from calibration.commands import CalibrateOptions, calibrate
    report = calibrate(CalibrateOptions(onnx=ONNX_DIR, data=DATA, split="navtrain", samples=8))

The command line only parses arguments into the options (parser defaults are read from the dataclasses);
drivever/cli.py mounts `COMMANDS`.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from calibration.stages import STAGES as PROFILE_STAGES
from drivever.stage import Command
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP

METHODS = ("minmax", "percentile", "entropy")
HEAD_CHOICES = ("auto", "int8", "fp32")


@dataclass(frozen=True)
class CalibrateOptions:
    """Static INT8 calibration of `onnx` on `samples` scenes of `split`, checked on held-out scenes."""

    onnx: Path  # onnx_dir written by export/to_onnx.py (INT8 graphs go here)
    data: Path  # data root with navsim_logs/, sensor_blobs/, metric_cache/
    split: str  # calibration split
    method: str = "minmax"  # activation range calibration, one of METHODS
    samples: int = 32  # calibration scenes
    per_channel: bool = False  # per-channel weight scales from the first rung
    eval_split: str | None = None  # held-out split (None: other scenes of `split`)
    eval_samples: int = 64  # held-out scenes
    scene_filter: str = DEFAULT_SPEC  # scene filter of both splits (scenes.scene_filters)
    candidates: int = 16  # fixed candidate count per scene for the heads' calibration and the report
    heads: str = "auto"  # quantize the heads: auto = only where INT8 is faster, int8, fp32
    threads: int = 2  # intra-op threads for evaluation and timing
    report: Path | None = None  # report .json (a .md beside it); None: ONNX_DIR/calibration_report.json
    debug_layers: bool = False  # always run the QDQ layer debugger
    seed: int = 0
    log: Callable[[str], None] = print  # progress lines

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method {self.method!r} is not one of {METHODS}")
        if self.heads not in HEAD_CHOICES:
            raise ValueError(f"heads {self.heads!r} is not one of {HEAD_CHOICES}")
        for name in ("samples", "eval_samples", "candidates", "threads"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")


@dataclass(frozen=True)
class ProfileOptions:
    """Per-stage latency of `onnx` (or, with `compare`, `onnx` as new against `compare` as old, interleaved)."""

    onnx: Path  # onnx_dir (FP32, plus INT8 if calibrated)
    out: Path  # REPORT.md (a .png plot and a .json of raw timings beside it)
    n: tuple[int, ...] = (1, 16, 64, 256)  # candidate counts
    threads: tuple[int, ...] = (2,)  # intra-op thread counts (compare uses the first)
    rounds: int = 30  # timed calls per cell
    max_seconds: float = 20.0  # time cap per cell; at least 3 rounds
    stages: tuple[str, ...] = PROFILE_STAGES  # a subset of PROFILE_STAGES
    warmup: int | None = None  # untimed calls per cell (None: 2 for heavy stages, 5 else)
    checkpoint: Path | None = None  # the same weights as a checkpoint: adds torch eager
    data: Path | None = None  # take the camera JPEGs from this data root (with split)
    split: str | None = None
    compare: Path | None = None  # OLD_DIR: time it against `onnx` interleaved and write the ratio table

    def __post_init__(self) -> None:
        object.__setattr__(self, "n", tuple(self.n))
        object.__setattr__(self, "threads", tuple(self.threads))
        object.__setattr__(self, "stages", tuple(self.stages))
        if self.rounds < 1:
            raise ValueError(f"rounds must be >= 1, got {self.rounds}")
        if not self.n or min(self.n) < 1 or not self.threads or min(self.threads) < 1:
            raise ValueError(f"n {self.n} and threads {self.threads} must be non-empty positive integers")
        bad = [s for s in self.stages if s not in PROFILE_STAGES]
        if bad or not self.stages:
            raise ValueError(f"unknown stages {bad or list(self.stages)}, expected some of {PROFILE_STAGES}")


def calibrate(options: CalibrateOptions) -> dict[str, Any]:
    """The calibrate stage: quantize, check, register `int8`; returns the report (see calibration.calibrate)."""
    from calibration.calibrate import calibrate as run_calibration

    o = options
    return run_calibration(o.onnx, o.data, o.split, method=o.method, samples=o.samples, per_channel=o.per_channel,
                           eval_split=o.eval_split, eval_samples=o.eval_samples, n_candidates=o.candidates,
                           heads=o.heads, threads=o.threads, seed=o.seed, report=o.report,
                           debug_layers=o.debug_layers, scene_filter=o.scene_filter, log=o.log)


def profile(options: ProfileOptions) -> dict[str, Any]:
    """The profile stage: the per-stage report, or with `compare` the interleaved ratio table; returns its data."""
    o = options
    if o.compare is not None:
        from calibration.compare import compare, ratio_table

        r = compare(o.onnx, o.compare, o.out, threads=o.threads[0], rounds=o.rounds, n_values=o.n,
                    max_seconds=o.max_seconds * 2 * (3 + len(o.n)))
        print(ratio_table(r))
        return r
    from calibration.profile import profile as run_profile

    return run_profile(o.onnx, o.out, n_values=o.n, threads=o.threads, rounds=o.rounds, checkpoint=o.checkpoint,
                       data=o.data, split=o.split, max_seconds=o.max_seconds, stages=o.stages, warmup=o.warmup)


# ---------------------------------------------------------------------------------------------- command line
def _ints(text: str) -> tuple[int, ...]:
    try:
        vals = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from None
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected positive integers")
    return vals


def _stages(text: str) -> tuple[str, ...]:
    vals = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in vals if s not in PROFILE_STAGES]
    if bad or not vals:
        raise argparse.ArgumentTypeError(f"unknown stages {bad or [text]}, expected some of {PROFILE_STAGES}")
    return vals


def _csv(values) -> str:
    return ",".join(str(v) for v in values)


def add_calibrate_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    d = CalibrateOptions
    p.add_argument("--onnx", required=True, type=Path, help="onnx_dir written by export/to_onnx.py (INT8 graphs go here)")
    p.add_argument("--data", required=True, type=Path, help="data root with navsim_logs/, sensor_blobs/, metric_cache/")
    p.add_argument("--split", required=True, help="calibration split")
    p.add_argument("--method", choices=METHODS, default=d.method,
                   help=f"activation range calibration (default {d.method})")
    p.add_argument("--samples", type=int, default=d.samples, help=f"calibration scenes (default {d.samples})")
    p.add_argument("--per-channel", action="store_true", help="per-channel weight scales from the first try")
    p.add_argument("--eval-split", default=d.eval_split,
                   help="held-out split for the accuracy report (default: other scenes of --split)")
    p.add_argument("--eval-samples", type=int, default=d.eval_samples,
                   help=f"held-out scenes (default {d.eval_samples})")
    p.add_argument("--scene-filter", default=d.scene_filter, help=SPEC_HELP + " (calibration and held-out splits)")
    p.add_argument("--candidates", type=int, default=d.candidates,
                   help=f"fixed candidate count per scene for the heads' calibration and the report "
                   f"(default {d.candidates})")
    p.add_argument("--heads", choices=HEAD_CHOICES, default=d.heads,
                   help=f"quantize the heads: auto = only if INT8 is faster there (default {d.heads})")
    p.add_argument("--threads", type=int, default=d.threads,
                   help=f"intra-op threads for evaluation/timing (default {d.threads})")
    p.add_argument("--report", type=Path, default=d.report,
                   help="report path (.json; a .md is written beside it); default ONNX_DIR/calibration_report.json")
    p.add_argument("--debug-layers", action="store_true", help="always run the QDQ layer debugger")
    p.add_argument("--seed", type=int, default=d.seed, help=f"scene selection and candidate jitter (default {d.seed})")
    return p


def run_calibrate(options: CalibrateOptions) -> int:
    """`drivever calibrate`: 0 when an INT8 configuration was accepted, 1 when none passed."""
    r = calibrate(options)
    if not r["accepted"]:
        print("drivever calibrate: no INT8 configuration met gate agreement >= 99 % and direction cosine >= 0.99",
              file=sys.stderr)
        return 1
    x = r["accepted"]["metrics"]
    print(f"int8 accepted ({r['accepted']['configuration']}): gate agreement {100 * x['gate_agreement']:.2f} %, "
          f"direction cosine {x['direction_cosine_mean']:.5f}, confidence MAE {x['confidence_mae']:.4f}, "
          f"refined L2 {x['refined_l2_mean_m']:.4f} m")
    return 0


def add_profile_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    d = ProfileOptions
    p.add_argument("--onnx", required=True, type=Path, help="onnx_dir (FP32, plus INT8 if calibrated)")
    p.add_argument("--out", required=True, type=Path, help="REPORT.md (a .png plot and a .json of raw timings beside it)")
    p.add_argument("--n", type=_ints, default=d.n, help=f"candidate counts (default {_csv(d.n)})")
    p.add_argument("--threads", type=_ints, default=d.threads, help=f"intra-op thread counts (default {_csv(d.threads)})")
    p.add_argument("--rounds", type=int, default=d.rounds, help=f"timed calls per cell (default {d.rounds})")
    p.add_argument("--max-seconds", type=float, default=d.max_seconds,
                   help=f"time cap per cell; at least 3 rounds (default {d.max_seconds:g})")
    p.add_argument("--stages", type=_stages, default=d.stages,
                   help=f"comma-separated subset of {_csv(PROFILE_STAGES)} (default all; the paper profile's "
                   "end-to-end rows take minutes on a CPU)")
    p.add_argument("--warmup", type=int, default=d.warmup, help="untimed calls per cell (default 2 for heavy stages, 5 else)")
    p.add_argument("--checkpoint", type=Path, default=d.checkpoint,
                   help="the same weights as a checkpoint: adds torch eager")
    p.add_argument("--data", type=Path, default=d.data, help="take the camera JPEGs from this data root (with --split)")
    p.add_argument("--split", default=d.split)
    p.add_argument("--compare", type=Path, default=d.compare, metavar="OLD_DIR",
                   help="time this onnx_dir (old) against --onnx (new) interleaved in one process and write the "
                   "ratio table (new / old p50 per stage, from four 1920x1080 JPEGs) to --out instead of the profile")
    return p


def run_profile(options: ProfileOptions) -> int:
    profile(options)
    return 0


COMMANDS: tuple[Command, ...] = (
    Command("calibrate", "static INT8 calibration of an onnx_dir on rendered scenes, with an accuracy report",
            add_calibrate_arguments, CalibrateOptions, run_calibrate),
    Command("profile", "per-stage latency report (p50/p90/p99, plot, verdict against the budget)",
            add_profile_arguments, ProfileOptions, run_profile),
)
_BY_NAME = {c.name: c for c in COMMANDS}


def main_calibrate(args: argparse.Namespace) -> int:
    """argparse handler (kept for callers that build a Namespace): parse into CalibrateOptions and run."""
    return _BY_NAME["calibrate"](args)


def main_profile(args: argparse.Namespace) -> int:
    """argparse handler (kept for callers that build a Namespace): parse into ProfileOptions and run."""
    return _BY_NAME["profile"](args)

