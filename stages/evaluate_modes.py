"""`drivever evaluate-modes`: test-time scaling on a multi-mode planner's native modes (its classifier's pick,
DriveVer's confidence as the selector, select then refine, refine then select, the oracle of K), every strategy
scored with PDMS and EPDMS: OUT.npz (the library: evaluation/native_modes.py)."""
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
class EvaluateModesOptions:
    """Select among a multi-mode planner's modes or refine one with DriveVer, on a test split: OUT.npz."""

    data: Path = flag(help="data root with navsim_logs/, sensor_blobs/ and metric_cache/")
    split: str = flag(help="test split, e.g. navtest")
    plans: Path = flag(help="the planner's modes with their scores (`drivever plan --modes --out PLANS.npz`)")
    direction: Path = flag(help="onnx_dir of DriveVer (direction target; FP32 graphs at the manifest's gate)")
    out: Path = flag(help="the evaluation to write (OUT.npz)")
    threads: int = flag(1, "ONNX Runtime intra-op threads per graph", parse=positive_int)
    scene_filter: str = flag(DEFAULT_SPEC, SPEC_HELP)
    parallel: Parallel = parallel_flags()
    quiet: bool = flag(False, "no progress bars", result=False)


def run(options: EvaluateModesOptions) -> dict:
    """Write OUT.npz; returns its summary (scenes, modes, gate, timings)."""
    from evaluation.native_modes import evaluate_native_modes

    o = options
    return evaluate_native_modes(data=o.data, split=o.split, plans=o.plans, direction=o.direction, out=o.out,
                                 threads=o.threads, scene_filter=o.scene_filter, parallel=o.parallel,
                                 progress=not o.quiet)


def main(options: EvaluateModesOptions) -> int:
    from evaluation.native_modes import STRATEGIES, NativeModes, load_native_modes, strategy_label

    info = run(options)
    nm = NativeModes(load_native_modes(options.out))
    print(f"{info['scenes']} scenes of {options.split}, {info['modes']} modes each; wrote {options.out}")
    for st in STRATEGIES:
        d = "" if st == "classifier" else f"  Δ {nm.delta('pdms', st).format()}"
        print(f"  {strategy_label(st, nm.k):<50} PDMS {100 * nm.mean('pdms', st):6.2f}{d}")
    return 0


STAGE = Stage("evaluate-modes", EvaluateModesOptions, run, main)
