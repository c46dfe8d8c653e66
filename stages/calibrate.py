"""`drivever calibrate`: static INT8 of an onnx_dir on rendered scenes, checked against FP32 on held-out scenes
(calibration/calibrate.py: the fallback ladder and the report), in place or into a calibrated copy (`--out`)."""
from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from calibration.choices import HEAD_CHOICES, METHODS
from scenes.scene_filters import DEFAULT_SPEC, SPEC_HELP
from runtime.engines import ONNXRUNTIME, parse_engine
from stages.argtypes import engine_specs, positive_int
from stages.flags import flag
from stages.stage import Stage


@dataclass(frozen=True)
class CalibrateOptions:
    """Static INT8 calibration of an onnx_dir on rendered scenes, with an accuracy report against FP32."""

    onnx: Path = flag(help="onnx_dir written by export/to_onnx.py (INT8 graphs go here unless --out)")
    data: Path = flag(help="data root with navsim_logs/, sensor_blobs/, metric_cache/")
    split: str = flag(help="calibration split")
    out: Path | None = flag(None, "write the calibrated onnx_dir (a copy of --onnx plus the INT8 graphs) here "
                                  "instead of calibrating --onnx in place; it appears whole or not at all, and an "
                                  "onnx_dir already there is replaced")
    method: str = flag("minmax", "activation range calibration", choices=METHODS)
    samples: int = flag(32, "calibration scenes", parse=positive_int)
    per_channel: bool = flag(False, "per-channel weight scales from the first try")
    eval_split: str | None = flag(None, "held-out split for the accuracy report (default: other scenes of --split)")
    eval_samples: int = flag(64, "held-out scenes", parse=positive_int)
    scene_filter: str = flag(DEFAULT_SPEC, SPEC_HELP + " (calibration and held-out splits)")
    candidates: int = flag(16, "fixed candidate count per scene for the heads' calibration and the report",
                           parse=positive_int)
    heads: str = flag("auto", "INT8 heads, tried before FP32 heads: static QDQ, dynamic per-channel, "
                                        "blockwise 8-bit weights; auto = each kind only where it is faster than FP32 "
                                        "there, fastest first; int8 = all three in that order", choices=HEAD_CHOICES)
    threads: int = flag(2, "intra-op threads for evaluation/timing", parse=positive_int)
    engines: tuple[str, ...] = flag((ONNXRUNTIME,), "comma-separated engines the INT8 graphs must pass the acceptance "
                                                    "on (each measured against FP32 on onnxruntime; the report and "
                                                    "the manifest list each): onnxruntime, openvino, openvino:bf16",
                                    parse=engine_specs)
    report: Path | None = flag(None, "report path (.json; a .md is written beside it); default "
                                     "OUT_OR_ONNX_DIR/calibration_report.json")
    debug_layers: bool = flag(False, "always run the QDQ layer debugger")
    seed: int = flag(0, "scene selection and candidate jitter")
    log: Callable[[str], None] = flag(print, cli=False)  # progress lines

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method {self.method!r} is not one of {METHODS}")
        if self.heads not in HEAD_CHOICES:
            raise ValueError(f"heads {self.heads!r} is not one of {HEAD_CHOICES}")
        object.__setattr__(self, "engines", tuple(self.engines))
        if not self.engines or len(set(self.engines)) != len(self.engines):
            raise ValueError(f"engines must name distinct engines, got {list(self.engines)}")
        for e in self.engines:
            parse_engine(e)
        for name in ("samples", "eval_samples", "candidates", "threads"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")


def run(options: CalibrateOptions) -> dict[str, Any]:
    """Quantize, check, register `int8` (in --onnx, or in the copy at --out); returns the report."""
    from calibration.calibrate import calibrate
    from evaluation.results_writer import code_revision

    o = options
    report = () if o.report is None else (o.report, o.report.with_suffix(".md"))  # rewritten: not a local change
    return calibrate(o.onnx, o.data, o.split, out=o.out, method=o.method, samples=o.samples,
                     per_channel=o.per_channel, eval_split=o.eval_split, eval_samples=o.eval_samples,
                     candidates=o.candidates, heads=o.heads, threads=o.threads, seed=o.seed, report=o.report,
                     debug_layers=o.debug_layers, scene_filter=o.scene_filter, engines=o.engines, log=o.log,
                     command=" ".join(STAGE.command_line(o)), code_revision=code_revision(ignore=report))


def main(options: CalibrateOptions) -> int:
    """0 when an INT8 configuration was accepted, 1 when none passed."""
    r = run(options)
    if not r["accepted"]:
        print("drivever calibrate: no INT8 configuration met gate agreement >= 99 % and direction cosine >= 0.99",
              file=sys.stderr)
        return 1
    x = r["accepted"]["metrics"]
    print(f"int8 accepted ({r['accepted']['configuration']}): gate agreement {100 * x['gate_agreement']:.2f} %, "
          f"direction cosine {x['direction_cosine_mean']:.5f}, confidence MAE {x['confidence_mae']:.4f}, "
          f"refined L2 {x['refined_l2_mean_m']:.4f} m")
    for e, y in x["engines"].items():
        print(f"  on {e}: gate agreement {100 * y['gate_agreement']:.2f} %, direction cosine "
              f"{y['direction_cosine_mean']:.5f}")
    return 0


STAGE = Stage("calibrate", CalibrateOptions, run, main)
