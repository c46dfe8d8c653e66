"""`drivever import-navsim-cache`: official NAVSIM v1.1 metric caches -> DriveVer metric caches, resumable (the
conversion: navsim_import/)."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from parallel import Parallel
from stages.flags import flag
from stages.parallel_flags import parallel_flags
from stages.stage import Stage

SUMMARY_NAME = "navsim_import_summary.json"  # OUT/SUMMARY_NAME: counts, per-file results, seconds


@dataclass(frozen=True)
class ImportOptions:
    """Convert official NAVSIM v1.1 metric caches into DriveVer's metric cache (no navsim / nuPlan needed).

    The caches are the lzma pickles written by NAVSIM's metric caching; a restricted unpickler admits only the
    classes a cache holds. Afterwards `drivever score / dataset` work on the data root (put the NAVSIM logs under
    DATA_DIR/navsim_logs/<split>). Re-running skips finished files.
    """

    cache: Path = flag(help="NAVSIM metric cache folder (holds metadata/ and <log>/unknown/<token>/metric_cache.pkl)")
    out: Path = flag(help="DriveVer data root; gets metric_cache/<log>/<token>.npz")
    parallel: Parallel = parallel_flags()
    overwrite: bool = flag(False, "convert again even where the output is up to date")
    quiet: bool = flag(False, "no progress bar", result=False)


def run(options: ImportOptions) -> dict:
    """Import, write OUT/navsim_import_summary.json and return the summary (counts, per-file results, seconds)."""
    import time

    from navsim_import.importer import import_navsim_cache, summarise
    from scenes.atomic import atomic_write_bytes

    o = options
    t = time.perf_counter()
    results = import_navsim_cache(o.cache, o.out, o.parallel, progress=not o.quiet, overwrite=o.overwrite)
    summary = summarise(results)
    summary["seconds"] = time.perf_counter() - t
    atomic_write_bytes(Path(o.out) / SUMMARY_NAME, json.dumps(summary, indent=1).encode())
    return summary


def main(options: ImportOptions) -> int:
    """Exit status 1 when a file failed."""
    import numpy as np

    from navsim_import.importer import format_summary

    summary = run(options)
    print(format_summary(summary, summary["seconds"]))
    imported = [r["seconds"] for r in summary["results"] if r["status"] == "imported"]
    if imported:
        print(f"median {1e3 * float(np.median(imported)):.1f} ms per imported file")
    print(f"wrote {Path(options.out) / SUMMARY_NAME}")
    return 1 if summary["failed"] else 0


STAGE = Stage("import-navsim-cache", ImportOptions, run, main)
