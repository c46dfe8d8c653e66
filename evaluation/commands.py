"""Argparse wiring of `drivever benchmark` and `drivever quickstart` (mounted by drivever/cli.py).

    drivever benchmark --out RUN_DIR [--scale small|quickstart|full] [--workers K] [--backend local|ray] [--results docs/results.md]
    drivever quickstart [--out RUN_DIR] [--workers K]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from drivever.parallel import add_parallel_arguments, parallel_from_args

DEFAULT_RESULTS = Path("docs/results.md")
QUICKSTART_DIR = Path("drivever-quickstart")


def add_benchmark_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    from evaluation.pipeline import SCALES

    p.add_argument("--out", required=True, type=Path,
                   help="run folder (data, dataset, checkpoints, ONNX, evaluation, report); resumed if it exists")
    p.add_argument("--scale", default="full", choices=sorted(SCALES),
                   help="full: >= 2,000 navtrain / 500 navtest scenes (default); quickstart: <= 15 min on 2 cores; "
                        "small: a few minutes (tests)")
    add_parallel_arguments(p, workers_default=2)  # world, dataset, scoring
    p.add_argument("--results", type=Path, default=DEFAULT_RESULTS,
                   help=f"the results document to write (default {DEFAULT_RESULTS}; figures go beside it)")
    p.add_argument("--progress", action="store_true", help="progress bars for every stage")
    p.add_argument("--no-browser", action="store_true",
                   help="do not write the scene browser (RUN_DIR/browser/index.html; `drivever browse` writes it later)")
    return p


def add_quickstart_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--out", type=Path, default=QUICKSTART_DIR, help=f"run folder (default ./{QUICKSTART_DIR})")
    add_parallel_arguments(p, workers_default=2)  # world, dataset, scoring
    p.add_argument("--results", type=Path, default=None, help="results document (default RUN_DIR/report/results.md)")
    p.add_argument("--progress", action="store_true", help="progress bars for every stage")
    p.add_argument("--no-browser", action="store_true", help="do not write the scene browser (RUN_DIR/browser)")
    return p


def _run(args, scale_name: str, command: str) -> dict:
    from evaluation.pipeline import SCALES, run_benchmark

    argv = ["drivever", command] + sys.argv[2:] if len(sys.argv) > 1 and sys.argv[1] == command else \
        ["drivever", command, "--out", str(args.out)] + (["--scale", scale_name] if command == "benchmark" else [])
    return run_benchmark(args.out, SCALES[scale_name], results=args.results, command_line=argv,
                         progress=args.progress, parallel=parallel_from_args(args), browser=not args.no_browser)


def main_benchmark(args: argparse.Namespace) -> int:
    out = _run(args, args.scale, "benchmark")
    print()
    print(out["report"]["summary_text"])
    print(out["report"]["latency_text"])
    print(f"results: {out['report']['results']}")
    if out["browser"]:
        print(f"scene browser: {out['browser']['out']}/index.html")
    return 0


def main_quickstart(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    out = _run(args, "quickstart", "quickstart")
    rep = out["report"]
    print()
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


COMMANDS = {
    "benchmark": (add_benchmark_arguments, main_benchmark,
                  "the whole pipeline (world -> dataset -> planners -> DriveVer -> export -> INT8 -> evaluation), "
                  "resumable, writing docs/results.md"),
    "quickstart": (add_quickstart_arguments, main_quickstart,
                   "the benchmark at a scale that finishes within 15 minutes on 2 CPU cores; prints the PDMS table"),
}
