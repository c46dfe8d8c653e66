"""`drivever browse`: a static scene browser of a benchmark run."""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from stages.argtypes import positive_int
from drivever.stage import Command


@dataclass(frozen=True)
class BrowseOptions:
    """Every test scene, every planner, what DriveVer did: RUN_DIR/browser/index.html (opens from disk)."""

    run_dir: Path
    out: Path | None = None  # default RUN_DIR/browser
    max_scenes: int | None = None  # only the first K test scenes (evaluation order); None = all
    workers: int = 2  # processes making the scene images
    quiet: bool = False


def browse(options: BrowseOptions) -> dict:
    """Build the site; returns its summary (out folder, scene count, sizes)."""
    from browser.site import build_site

    return build_site(options.run_dir, options.out, max_scenes=options.max_scenes, progress=not options.quiet,
                      workers=options.workers)


def _browse(options: BrowseOptions) -> int:
    print(f"open {browse(options)['out']}/index.html")
    return 0


def _browse_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR",
                   help="a finished `drivever benchmark` run folder (its world, plan, evaluate and report outputs)")
    p.add_argument("--out", type=Path, default=BrowseOptions.out,
                   help="site folder (default RUN_DIR/browser); open OUT/index.html from disk, no server needed")
    p.add_argument("--max-scenes", type=positive_int, default=BrowseOptions.max_scenes,
                   help="only the first K test scenes (in evaluation order) get rows and pages (default: all)")
    p.add_argument("--workers", type=positive_int, default=BrowseOptions.workers,
                   help=f"processes making the scene images (BEV, camera copies); default {BrowseOptions.workers}")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


COMMANDS = (
    Command("browse", "write a static scene browser of a benchmark run: every test scene, every planner, what "
            "DriveVer did", _browse_arguments, BrowseOptions, _browse),
)
