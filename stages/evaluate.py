"""`drivever evaluate`: every planner's plans on a test split through every verifier variant (the product path,
the ablations, test-time scaling), scored with PDMS (v1.1) and EPDMS (v2): EVAL_DIR/<planner>.npz each."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from evaluation.evaluate import EvalOptions
from parallel import Parallel
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP
from stages.argtypes import floats, positive_int
from stages.flags import Flag, flag, nested
from stages.parallel_flags import parallel_flags
from stages.stage import Stage


def _csv(values) -> str:
    return ",".join(f"{v:g}" for v in values)


@dataclass(frozen=True)
class EvaluateOptions:
    """Score every planner's plans of a test split as they are and with DriveVer (FP32, INT8 when calibrated), its
    ablations and test-time scaling; writes OUT/<planner>.npz (what the benchmark's report reads)."""

    data: Path = flag(help="data root with navsim_logs/, sensor_blobs/ and metric_cache/")
    split: str = flag(help="test split, e.g. navtest")
    plans: Path = flag(help="folder of <planner>.npz plans files (`drivever plan --out PLANS/<planner>.npz`)")
    planners: tuple[str, ...] = flag(help="planner names: PLANS/<name>.npz for each")
    direction: Path = flag(help="onnx_dir of DriveVer (direction target; its INT8 graphs too when calibrated)")
    out: Path = flag(help="evaluation folder: gets <planner>.npz per planner")
    residual: Path | None = flag(None, "onnx_dir of the residual-target DriveVer (the target ablation)")
    evaluation: EvalOptions = nested(
        EvalOptions,
        thresholds=Flag("gate sweep at the manifest's alpha", parse=floats, show=_csv),
        alphas=Flag("step sweep at the manifest's threshold", parse=floats, show=_csv),
        max_steps=Flag("iterative refinement: at most K verify steps", parse=positive_int),
        best_of=Flag("best-of-N: the planner's trajectory and N - 1 variants", parse=positive_int),
        threads=Flag("ONNX Runtime intra-op threads per graph (latency is measured on this many)",
                     parse=positive_int),
        ablations=Flag("the ablations, sweeps and test-time scaling; --no-ablations: only the original and "
                       "DriveVer FP32 / INT8, from scene tokens encoded once per scene (no latency)"),
        latency_scenes=Flag("time the product path (images in) on the first N scenes of each planner only, the rest "
                            "refined from the scene tokens encoded once per scene (the same numbers); 0: every scene"),
    )
    scene_filter: str = flag(DEFAULT_SPEC, SPEC_HELP)
    parallel: Parallel = parallel_flags()
    quiet: bool = flag(False, "no progress bars", result=False)


def run(options: EvaluateOptions) -> dict:
    """Write OUT/<planner>.npz for every planner; returns the evaluation's summary (scenes, timings, gate)."""
    from evaluation.evaluate import evaluate

    o = options
    return evaluate(data=o.data, split=o.split, plans=o.plans, planners=o.planners, direction=o.direction,
                    residual=o.residual, out=o.out, evaluation=o.evaluation, scene_filter=o.scene_filter,
                    parallel=o.parallel, progress=not o.quiet)


def main(options: EvaluateOptions) -> int:
    info = run(options)
    print(f"evaluated {len(options.planners)} planners on {info['scenes']} scenes of {options.split} "
          f"(INT8: {'yes' if info['int8'] else 'no'}); wrote {options.out}/<planner>.npz")
    return 0


STAGE = Stage("evaluate", EvaluateOptions, run, main)
