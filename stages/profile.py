"""`drivever profile`: the per-stage latency report of an onnx_dir on one or more engines (profiling/profile.py), with
`--compare` two onnx_dirs timed interleaved in one process (profiling/compare.py), or with `--edge-sizes` the
largest edge input size that meets the budget on this machine, measured (profiling/edge_size.py)."""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from export.profiles import DEFAULT_REALTIME_BUDGET_MS
from profiling.stage_timers import STAGES
from runtime.engines import ENGINE_CHOICES, INFERENCE_PRECISIONS, ONNXRUNTIME, parse_engine
from stages.argtypes import engine_specs, image_sizes_hw, ints
from stages.flags import flag
from stages.stage import Stage

EDGE_SIZES = ("98x168", "126x224", "140x238", "168x294")  # the sizes docs/perf/ reports were measured at (help text)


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

    out: Path = flag(help="REPORT.md (a .png plot and a .json of raw timings beside it), or a folder (a path not "
                          "ending in .md, e.g. docs/perf): the report is then named for this machine's CPU class "
                          "there (profiling/cpu.py, e.g. docs/perf/zen5-avx512-vnni.md)")
    onnx: Path | None = flag(None, "onnx_dir (FP32, plus INT8 if calibrated); not with --edge-sizes")
    engine: tuple[str, ...] = flag((ONNXRUNTIME,), "comma-separated engines timed side by side in one run: "
                                                   f"{', '.join(ENGINE_CHOICES)}, each optionally with :"
                                                   f"{'/:'.join(INFERENCE_PRECISIONS)} float math (openvino:bf16); "
                                                   "auto picks the faster installed engine when it loads and the "
                                                   "report says which", parse=engine_specs)
    edge_sizes: tuple[str, ...] = flag((), "instead of --onnx: export the edge architecture with random weights "
                                           "at each per-camera size HxW (comma-separated, e.g. "
                                           f"{','.join(EDGE_SIZES)}), time it on every --engine and name the "
                                           "largest size whose end to end (gate open, one candidate) meets "
                                           "--budget-ms here", parse=image_sizes_hw)
    budget_ms: float = flag(DEFAULT_REALTIME_BUDGET_MS, "--edge-sizes: the end-to-end budget [ms] a size must meet "
                                                        "(a profile of --onnx uses its manifest's)")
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
    concurrent_heads: bool = flag(False, "open the ONNX Runtime Verifiers with concurrent_heads=True: each head "
                                         "graph on one thread and, for one candidate, the refinement beside the "
                                         "gate on a second thread (OpenVINO backends as usual; not with --compare)")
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
        object.__setattr__(self, "engine", tuple(self.engine))
        object.__setattr__(self, "edge_sizes", tuple(self.edge_sizes))
        for e in self.engine:
            parse_engine(e)
        if not self.engine:
            raise ValueError("engine: name at least one engine")
        if (self.onnx is None) == (not self.edge_sizes):
            raise ValueError("give exactly one of --onnx ONNX_DIR (profile it) and --edge-sizes HxW,... (find the "
                             f"largest edge size for this machine), got onnx={self.onnx} and "
                             f"edge_sizes={list(self.edge_sizes)}")
        if self.compare is not None and self.concurrent_heads:
            raise ValueError("--concurrent-heads is not taken by --compare (it times two onnx_dirs as they load)")
        if self.compare is not None and self.onnx is None:
            raise ValueError("--compare OLD_DIR needs --onnx NEW_DIR")
        if not self.budget_ms > 0:
            raise ValueError(f"budget_ms must be > 0, got {self.budget_ms}")


def report_path(out: Path) -> Path:
    """`out` when it names a .md file, else `out` is a folder and the report is <CPU class>.md inside it."""
    if out.suffix.lower() == ".md":
        return out
    from profiling.cpu import cpu_description

    return out / f"{cpu_description().class_name}.md"


def run(options: ProfileOptions) -> dict[str, Any]:
    """The per-stage report, or with `compare` the interleaved ratio table; returns its data (also written)."""
    o = options
    out = report_path(Path(o.out))
    out.parent.mkdir(parents=True, exist_ok=True)
    if o.edge_sizes:
        from profiling.edge_size import edge_size_sweep

        return edge_size_sweep(out, sizes=o.edge_sizes, engines=o.engine, threads=o.threads[0], rounds=o.rounds,
                               max_seconds=o.max_seconds * 2 * (1 + 3 * len(o.engine)), budget_ms=o.budget_ms,
                               data=o.data, split=o.split, command=" ".join(STAGE.command_line(o)), log=o.log,
                               concurrent_heads=o.concurrent_heads)
    if o.compare is not None:
        from profiling.compare import compare

        return compare(o.onnx, o.compare, out, threads=o.threads[0], rounds=o.rounds, n_values=o.n,
                       max_seconds=o.max_seconds * 2 * (3 + len(o.n)), log=o.log)
    from profiling.profile import profile

    return profile(o.onnx, out, n_values=o.n, threads=o.threads, rounds=o.rounds, checkpoint=o.checkpoint,
                   data=o.data, split=o.split, max_seconds=o.max_seconds, stages=o.stages, warmup=o.warmup,
                   engines=o.engine, log=o.log, concurrent_heads=o.concurrent_heads)


def main(options: ProfileOptions) -> int:
    r = run(options)
    if options.edge_sizes:
        print(r["answer_text"])
        return 0
    if options.compare is not None:
        from profiling.compare import ratio_table

        print(ratio_table(r))
    return 0


STAGE = Stage("profile", ProfileOptions, run, main)
