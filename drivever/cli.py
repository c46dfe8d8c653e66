"""`drivever` command line: one subcommand per stage (stages/<name>.py), its parser generated from the stage's
options dataclass (stages/flags.py), so a Python caller, the command line and the benchmark's recorded commands
run the same stage with the same defaults. Stage modules import their heavy dependencies inside `run`, so
building the parser stays fast.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from drivever.reproducible import FLAG, is_pinned, reexec_pinned
from parallel import TasksFailed

# stages/<module>.py, each with a STAGE, in the order of `drivever --help`: the pipeline, then the tools
STAGE_MODULES = ("world", "show", "scene_filter", "score", "dataset", "dataset_stats", "anchors", "train_planner",
                 "plan", "cache_tokens", "train", "export", "import_navsim_cache", "parity", "calibrate", "profile",
                 "evaluate", "evaluate_modes", "verify", "benchmark", "quickstart", "browse")
ORDER = ("world", "show", "scene-filter", "score", "dataset", "dataset-stats", "anchors", "train-planner", "plan",
         "cache-tokens", "train", "export", "calibrate", "profile", "evaluate", "evaluate-modes", "verify", "benchmark",
         "quickstart", "browse", "import-navsim-cache", "parity")


def commands() -> list:
    """Every stage, in ORDER (unlisted ones last, by name)."""
    found = [importlib.import_module(f"stages.{m}").STAGE for m in STAGE_MODULES]
    names = [c.name for c in found]
    if len(set(names)) != len(names):
        raise RuntimeError(f"duplicate command names in {names}")
    return sorted(found, key=lambda c: (ORDER.index(c.name) if c.name in ORDER else len(ORDER), c.name))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="drivever",
        description="DriveVer: a test-time verifier for end-to-end driving planners. Stages: build a synthetic "
        "NAVSIM-format world (world, show), pick its challenging scenes (scene-filter), score trajectories with "
        "NAVSIM's PDM score (score), build the verification dataset (dataset, dataset-stats), train and run base "
        "planners (train-planner, plan), cache scene tokens and train DriveVer (cache-tokens, train), export it to "
        "ONNX (export), calibrate and profile its ONNX graphs (calibrate, profile), verify plans (verify), run the "
        "whole benchmark (benchmark, quickstart) and browse it (browse); import real NAVSIM metric caches "
        "(import-navsim-cache) and check the scorer against official NAVSIM results (parity).",
    )
    p.add_argument(FLAG, action="store_true",
                   help="the same trained bytes on every x86 CPU class: pin torch, oneDNN, MKL, numpy and OpenBLAS to "
                        "their AVX2 kernels and fix auto thread counts (re-runs the command in that environment; "
                        "drivever/reproducible.py)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for cmd in commands():
        sp = sub.add_parser(cmd.name, help=cmd.summary, description=cmd.summary)
        cmd.add_arguments(sp)
        sp.set_defaults(func=cmd)
    return p


def main(argv: list[str] | None = None) -> int:
    entry = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == [FLAG] and not is_pinned():
        if not entry:
            raise ValueError(f"{FLAG} pins libraries before they load: run it as a command (drivever {FLAG} ...)")
        reexec_pinned(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as e:
        print(f"drivever {args.command}: error: {e}", file=sys.stderr)
        return 2
    except TasksFailed as e:  # the other logs are written; a rerun resumes with the failed ones
        print(f"drivever {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
