"""`drivever browse`: a static scene browser of a benchmark run (browser/site.py), opened from disk."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from stages.argtypes import positive_int
from stages.flags import flag
from stages.stage import Stage


@dataclass(frozen=True)
class BrowseOptions:
    """Write a static scene browser of a benchmark run: every test scene, every planner, what DriveVer did."""

    run_dir: Path = flag(help="a finished `drivever benchmark` run folder (its world, plan, evaluate and report "
                              "outputs)", positional=True, metavar="RUN_DIR")
    out: Path | None = flag(None, "site folder (default RUN_DIR/browser); open OUT/index.html from disk, no server "
                                  "needed")
    max_scenes: int | None = flag(None, "only the first K test scenes (in evaluation order) get rows and pages "
                                        "(default: all)", parse=positive_int)
    workers: int = flag(2, "processes making the scene images (BEV, camera copies)", parse=positive_int,
                       result=False)
    quiet: bool = flag(False, "no progress bar", result=False)


def run(options: BrowseOptions) -> dict:
    """Build the site; returns its summary (out folder, scene count, sizes)."""
    from browser.site import build_site

    o = options
    return build_site(o.run_dir, o.out, max_scenes=o.max_scenes, progress=not o.quiet, log=print,
                      workers=o.workers)


def main(options: BrowseOptions) -> int:
    print(f"open {run(options)['out']}/index.html")
    return 0


STAGE = Stage("browse", BrowseOptions, run, main)
