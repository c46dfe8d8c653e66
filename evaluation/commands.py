"""`drivever benchmark`, `quickstart` and `verify` (mounted by drivever/cli.py).

    drivever benchmark --out RUN_DIR [--scale small|quickstart|full] [--workers K] [--backend local|ray] [--results docs/results.md]
    drivever quickstart [--out RUN_DIR] [--workers K]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from parallel import add_parallel_arguments
from drivever.stage import Command, options_from_args
from evaluation.run_layout import BENCHMARK_WORKERS, SCALES, SCENE_FILTERS, BenchmarkOptions, QuickstartOptions
from evaluation.verify_command import COMMAND as VERIFY

def _scene_filter_argument(p: argparse.ArgumentParser) -> None:
    defaults = ", ".join(f"{name} {s.scene_filter}" for name, s in SCALES.items())
    p.add_argument("--scene-filter", choices=SCENE_FILTERS, default=BenchmarkOptions.scene_filter,
                   help="which scenes of navtrain and navtest the run uses: challenging = NAVSIM-style filtered "
                        "splits (constant velocity fails, the human passes; NAVSIM's navtrain/navtest are such "
                        f"splits), all = every scene (default: the scale's: {defaults})")


def _benchmark_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, type=Path,
                   help="run folder (data, dataset, checkpoints, ONNX, evaluation, report); resumed if it exists")
    p.add_argument("--scale", default=BenchmarkOptions.scale, choices=sorted(SCALES),
                   help="full: >= 2,000 navtrain / 500 navtest scenes (default); quickstart: <= 15 min on 2 cores; "
                        "small: a few minutes (tests)")
    _scene_filter_argument(p)
    add_parallel_arguments(p, workers_default=BENCHMARK_WORKERS)  # world, dataset, scoring
    p.add_argument("--results", type=Path, default=BenchmarkOptions.results,
                   help=f"the results document to write (default {BenchmarkOptions.results}; figures go beside it)")
    p.add_argument("--progress", action="store_true", help="progress bars for every stage")
    p.add_argument("--no-browser", action="store_true",
                   help="do not write the scene browser (RUN_DIR/browser/index.html; `drivever browse` writes it later)")


def _quickstart_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=QuickstartOptions.out, help=f"run folder (default ./{QuickstartOptions.out})")
    _scene_filter_argument(p)
    add_parallel_arguments(p, workers_default=BENCHMARK_WORKERS)  # world, dataset, scoring
    p.add_argument("--results", type=Path, default=QuickstartOptions.results,
                   help="results document (default RUN_DIR/report/results.md)")
    p.add_argument("--progress", action="store_true", help="progress bars for every stage")
    p.add_argument("--no-browser", action="store_true", help="do not write the scene browser (RUN_DIR/browser)")


def _options(args: argparse.Namespace, cls: type, command: str) -> BenchmarkOptions:
    scale = getattr(args, "scale", cls.scale)
    argv = ["drivever", command] + sys.argv[2:] if len(sys.argv) > 1 and sys.argv[1] == command else \
        ["drivever", command, "--out", str(args.out)] + (["--scale", scale] if command == "benchmark" else [])
    return options_from_args(cls, argparse.Namespace(**{**vars(args), "scale": scale}, browser=not args.no_browser,
                                                     command_line=tuple(argv)))


def _benchmark(options: BenchmarkOptions) -> int:
    from evaluation.pipeline import run_benchmark

    out = run_benchmark(options)
    print()
    print(out["report"]["scenes_text"])
    print(out["report"]["summary_text"])
    print(out["report"]["latency_text"])
    print(f"results: {out['report']['results']}")
    if out["browser"]:
        print(f"scene browser: {out['browser']['out']}/index.html")
    return 0


def _quickstart(options: BenchmarkOptions) -> int:
    from evaluation.pipeline import run_benchmark

    t0 = time.perf_counter()
    out = run_benchmark(options)
    rep = out["report"]
    print()
    print(rep["scenes_text"])
    print("PDMS on navtest (%), DriveVer FP32 at the default gate; Δ in points with a 95% paired bootstrap CI:")
    print(rep["summary_text"])
    print()
    print("Latency:")
    print(rep["latency_text"])
    print()
    print(f"every table, ablation and figure: {rep['results']}  (wall time {(time.perf_counter() - t0) / 60:.1f} min)")
    if out["browser"]:
        print(f"scene browser: {out['browser']['out']}/index.html")
    return 0


COMMANDS = (
    VERIFY,
    Command("benchmark", "the whole pipeline (world -> dataset -> planners -> DriveVer -> export -> INT8 -> "
            "evaluation), resumable, writing docs/results.md", _benchmark_arguments, BenchmarkOptions, _benchmark,
            lambda args: _options(args, BenchmarkOptions, "benchmark")),
    Command("quickstart", "the benchmark at a scale that finishes within 15 minutes on 2 CPU cores; prints the PDMS "
            "table", _quickstart_arguments, QuickstartOptions, _quickstart,
            lambda args: _options(args, QuickstartOptions, "quickstart")),
)
