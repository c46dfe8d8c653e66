"""Argparse wiring of `drivever browse` (mounted by drivever/cli.py)."""
from __future__ import annotations

import argparse
from pathlib import Path

from drivever.argtypes import positive_int


def add_browse_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR",
                   help="a finished `drivever benchmark` run folder (its world, plan, evaluate and report outputs)")
    p.add_argument("--out", type=Path, default=None,
                   help="site folder (default RUN_DIR/browser); open OUT/index.html from disk, no server needed")
    p.add_argument("--max-scenes", type=positive_int, default=None,
                   help="only the first K test scenes (in evaluation order) get rows and pages (default: all)")
    p.add_argument("--workers", type=positive_int, default=2,
                   help="processes making the scene images (BEV, camera copies); default 2")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main_browse(args: argparse.Namespace) -> int:
    from browser.site import build_site

    info = build_site(args.run_dir, args.out, max_scenes=args.max_scenes, progress=not args.quiet,
                      workers=args.workers)
    print(f"open {info['out']}/index.html")
    return 0


COMMANDS = {
    "browse": (add_browse_arguments, main_browse,
               "write a static scene browser of a benchmark run: every test scene, every planner, what DriveVer did"),
}
