"""Resumable stages of a benchmark run: each writes `RUN_DIR/stages/<stage>.json` with its parameters, the sha256
of its inputs and outputs, and its wall time.

A later run skips the stage when the manifest's parameters and input checksums equal the current ones and every
output still has its recorded checksum; otherwise the stage runs again (its outputs are cleared first unless an
interrupted attempt with the same parameters and inputs left them, in which case the stage's own resume picks
them up). The manifest is written last and atomically, so a stage is done exactly when its manifest says so.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from runtime.manifest import sha256_file
from scenes.atomic import atomic_open

STAGE_FORMAT = "drivever-benchmark-stage/1"


_HASH_MEMO: dict[tuple, str] = {}


def file_sha256(path: Path) -> str:
    """sha256 of a file, memoised by (path, size, mtime): a stage's outputs are hashed again at every check."""
    st = path.stat()
    key = (str(path), st.st_size, st.st_mtime_ns)
    if key not in _HASH_MEMO:
        _HASH_MEMO[key] = sha256_file(path)
    return _HASH_MEMO[key]


def tree_sha256(path: str | os.PathLike, exclude: tuple[str, ...] = ()) -> str | None:
    """sha256 of a file, or of a folder's (relative path, file sha256) list; None when it does not exist.

    `exclude`: top-level entries of a folder left out (written by later stages or holding timings)."""
    path = Path(path)
    if path.is_file():
        return file_sha256(path)
    if not path.is_dir():
        return None
    h = hashlib.sha256()
    for p in sorted(path.rglob("*")):
        rel = p.relative_to(path)
        if rel.parts[0] in exclude or not p.is_file() or p.name.endswith(".tmp"):
            continue
        h.update(f"{rel.as_posix()}\0{file_sha256(p)}\n".encode())
    return h.hexdigest()


@dataclass
class Output:
    path: Path
    exclude: tuple[str, ...] = ()  # top-level entries left out of the checksum (and never cleared)


@dataclass
class StageRecord:
    name: str
    skipped: bool
    seconds: float  # wall time of the run that produced the outputs
    seconds_now: float  # wall time spent on it in this invocation (checks only, when skipped)
    command: list[str] = field(default_factory=list)
    info: dict = field(default_factory=dict)


def write_json(path: Path, obj) -> None:
    """Pretty JSON written atomically (non-JSON values as str)."""
    with atomic_open(path, "w") as f:
        json.dump(obj, f, indent=1, sort_keys=True, default=str)


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def _clear(out: Output) -> None:
    p = out.path
    if p.is_file() or p.is_symlink():
        p.unlink()
    elif p.is_dir():
        for child in p.iterdir():
            if child.name in out.exclude:
                continue
            shutil.rmtree(child) if child.is_dir() else child.unlink()


class Run:
    """A benchmark run folder and its stage manifests."""

    def __init__(self, run_dir: str | os.PathLike, log: Callable[[str], None] = print):
        self.dir = Path(run_dir)
        self.stages_dir = self.dir / "stages"
        self.stages_dir.mkdir(parents=True, exist_ok=True)
        self.log = log
        self.records: list[StageRecord] = []

    def rel(self, p: Path) -> str:
        try:
            return Path(p).resolve().relative_to(self.dir.resolve()).as_posix()
        except ValueError:
            return str(p)

    def checksums(self, items: list[Output]) -> dict[str, str | None]:
        return {self.rel(o.path): tree_sha256(o.path, o.exclude) for o in items}

    def stage(self, name: str, params: dict, inputs: list[Output], outputs: list[Output],
              fn: Callable[[], dict | None], command: list[str] | None = None) -> StageRecord:
        """Run `fn` unless the stage's manifest matches; `fn` writes `outputs` and may return info for the record."""
        t0 = time.perf_counter()
        params = json.loads(json.dumps(params, sort_keys=True, default=str))  # as it will read back
        manifest_path = self.stages_dir / f"{name}.json"
        attempt_path = self.stages_dir / f"{name}.attempt.json"
        ins = self.checksums(inputs)
        missing = [k for k, v in ins.items() if v is None]
        if missing:
            raise FileNotFoundError(f"stage {name}: inputs {missing} do not exist (an earlier stage failed?)")
        old = _read_json(manifest_path)
        if (old is not None and old.get("format") == STAGE_FORMAT and old.get("params") == params
                and old.get("inputs") == ins and old.get("outputs") == self.checksums(outputs)):
            rec = StageRecord(name, True, float(old.get("seconds", 0.0)), time.perf_counter() - t0,
                              old.get("command", []), old.get("info", {}))
            self.log(f"[{name}] up to date (made in {rec.seconds:.1f} s), skipped")
            self.records.append(rec)
            return rec
        key = {"params": params, "inputs": ins}
        if _read_json(attempt_path) != key:  # a different attempt left these outputs: start clean
            for o in outputs:
                _clear(o)
        write_json(attempt_path, key)
        if manifest_path.exists():
            manifest_path.unlink()
        self.log(f"[{name}] running" + (f": {' '.join(command)}" if command else ""))
        t_run = time.perf_counter()
        info = fn() or {}
        seconds = time.perf_counter() - t_run
        outs = self.checksums(outputs)
        absent = [k for k, v in outs.items() if v is None]
        if absent:
            raise RuntimeError(f"stage {name} finished without writing {absent}")
        write_json(manifest_path, {"format": STAGE_FORMAT, "stage": name, "params": params, "inputs": ins,
                                    "outputs": outs, "seconds": seconds, "command": command or [], "info": info,
                                    "finished_unix": time.time()})
        attempt_path.unlink(missing_ok=True)
        rec = StageRecord(name, False, seconds, time.perf_counter() - t0, command or [], info)
        self.log(f"[{name}] done in {seconds:.1f} s")
        self.records.append(rec)
        return rec
