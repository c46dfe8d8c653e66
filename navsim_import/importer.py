"""Official NAVSIM v1.1 metric caches -> DriveVer metric caches, resumable (`drivever import-navsim-cache`:
stages/import_navsim_cache.py).

Walks the cache the way NAVSIM lays it out (fixture README ``navsim-cache-v1.1``, "How navsim lays a cache
out"): the paths listed in ``metadata/*.csv`` (re-rooted: their last four components
``<log>/<scenario type>/<token>/metric_cache.pkl`` under the cache folder) plus any
``*/*/*/metric_cache.pkl`` on disk. Each file is read with the restricted unpickler, converted and written to
``<out>/metric_cache/<log>/<token>.npz`` atomically. A converted file records the sha256 of its source, so a
second run skips what is done and redoes what changed. Every file ends up imported, skipped or failed, with
the reason.
"""
from __future__ import annotations

import csv
import os
import time
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

from parallel import Parallel, map_logs
from runtime.manifest import sha256_file
from scenes.metric_cache import cache_path, load_metric_cache, save_metric_cache

CACHE_FILE_NAME = "metric_cache.pkl"


@dataclass(frozen=True)
class FileResult:
    """What happened to one cache file: status imported / skipped / failed, and why."""

    source: str  # relative to the cache folder
    status: str
    reason: str = ""
    log_name: str = ""
    token: str = ""
    seconds: float = 0.0


def find_cache_files(cache_dir: str | os.PathLike) -> tuple[list[Path], list[FileResult]]:
    """Cache files under `cache_dir` (metadata CSVs and the folder layout), and failures for listed-but-missing."""
    cache_dir = Path(cache_dir)
    if not cache_dir.is_dir():
        raise FileNotFoundError(f"NAVSIM metric cache folder not found: {cache_dir}")
    found: dict[Path, None] = {}
    missing: list[FileResult] = []
    for meta in sorted((cache_dir / "metadata").glob("*.csv")):
        with open(meta, newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header != ["file_name"]:
                raise ValueError(f"{meta}: header is {header}, expected ['file_name'] (NAVSIM cache metadata)")
            for line, row in enumerate(reader, start=2):
                parts = Path(row[0]).parts if row else ()
                if len(parts) < 4 or parts[-1] != CACHE_FILE_NAME:
                    raise ValueError(f"{meta} line {line}: {row!r} is not .../<log>/<type>/<token>/{CACHE_FILE_NAME}")
                path = cache_dir.joinpath(*parts[-4:])
                if path.is_file():
                    found[path] = None
                else:
                    missing.append(FileResult(str(path.relative_to(cache_dir)), "failed",
                                              f"listed in {meta.name} but not found"))
    for path in sorted(cache_dir.glob(f"*/*/*/{CACHE_FILE_NAME}")):
        found.setdefault(path, None)
    return sorted(found), missing


def _imported_source_hash(path: Path) -> str | None:
    try:
        return load_metric_cache(path).metadata.get("source_sha256")
    except (ValueError, FileNotFoundError):
        return None


def import_file(source: Path, cache_dir: Path, out_root: Path, overwrite: bool = False) -> FileResult:
    """Convert one cache file; never raises for a bad file (the result says why it failed)."""
    from navsim_import.convert import convert_metric_cache
    from navsim_import.unpickler import read_cache_file

    t = time.perf_counter()
    rel = str(source.relative_to(cache_dir))
    log_name, token = source.parts[-4], source.parts[-2]
    out = cache_path(out_root, log_name, token)
    try:
        digest = sha256_file(source)
        if not overwrite and out.is_file():
            if _imported_source_hash(out) == digest:
                return FileResult(rel, "skipped", "already imported (same source sha256)", log_name, token)
        cache = convert_metric_cache(read_cache_file(source), {"source": rel, "source_sha256": digest})
        if (cache.log_name, cache.token) != (log_name, token):
            raise ValueError(f"its file_path names log {cache.log_name!r} / token {cache.token!r}, but it lies in "
                             f"{log_name}/.../{token}")
        save_metric_cache(cache, out)
    except (ValueError, FileNotFoundError, OSError) as e:
        return FileResult(rel, "failed", f"{type(e).__name__}: {e}", log_name, token, time.perf_counter() - t)
    return FileResult(rel, "imported", "", log_name, token, time.perf_counter() - t)


def _import_job(args: tuple[str, str, str, bool]) -> FileResult:
    source, cache_dir, out_root, overwrite = args
    return import_file(Path(source), Path(cache_dir), Path(out_root), overwrite)


def import_navsim_cache(cache_dir: str | os.PathLike, out_root: str | os.PathLike, parallel: Parallel | None = None,
                        progress: bool = True, overwrite: bool = False) -> list[FileResult]:
    """Import every cache file of `cache_dir` into `out_root`; one FileResult per file, sorted by source.

    parallel: the backend (default: one local process); the files written do not depend on it."""
    cache_dir, out_root = Path(cache_dir), Path(out_root)
    files, results = find_cache_files(cache_dir)
    if not files and not results:
        raise FileNotFoundError(f"no NAVSIM metric cache files (*/*/*/{CACHE_FILE_NAME}, metadata/*.csv) "
                                f"in {cache_dir}")
    jobs = [(str(f), str(cache_dir), str(out_root), overwrite) for f in files]
    results += map_logs(_import_job, jobs, [j[0] for j in jobs], parallel or Parallel(),
                        desc="import NAVSIM metric cache", unit="file", progress=progress)
    return sorted(results, key=lambda r: r.source)


def summarise(results: list[FileResult]) -> dict:
    """Counts per status and every file's result (JSON-able)."""
    counts = {s: sum(r.status == s for r in results) for s in ("imported", "skipped", "failed")}
    return {"files": len(results), **counts, "results": [asdict(r) for r in results]}


def format_summary(summary: dict, seconds: float) -> str:
    """The counts, each skip reason and every failure, one line each."""
    lines = [f"{summary['files']} cache files: {summary['imported']} imported, {summary['skipped']} skipped, "
             f"{summary['failed']} failed ({seconds:.1f} s)"]
    skipped = Counter(r["reason"] for r in summary["results"] if r["status"] == "skipped")
    lines += [f"  skipped {n}: {reason}" for reason, n in sorted(skipped.items())]
    lines += [f"  failed: {r['source']}: {r['reason']}" for r in summary["results"] if r["status"] == "failed"]
    return "\n".join(lines)

