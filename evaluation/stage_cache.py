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

STAGE_FORMAT = "drivever-benchmark-stage/2"  # 2: the commands each stage ran, runnable inside the run folder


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
    commands: list[list[str]] = field(default_factory=list)  # what it ran, `drivever ...` inside the run folder
    info: dict = field(default_factory=dict)
    group: str | None = None  # stages that ran side by side (Run.stage_group) share a group ...
    group_seconds: float | None = None  # ... and its wall time, counted once in a run's total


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
              fn: Callable[[], dict | None], commands: list[list[str]] | None = None) -> StageRecord:
        """Run `fn` unless the stage's manifest matches; `fn` writes `outputs` and may return info for the record."""
        return self.stage_group(None, [StageSpec(name, params, inputs, outputs, fn, commands)], one_after_another)[0]

    def stage_group(self, group: str | None, specs: list["StageSpec"],
                    run_pending: Callable[[list["StageSpec"]], list[tuple[dict | None, float]]]) -> list[StageRecord]:
        """Stages checked one by one as `stage` does, whose pending work `run_pending` runs together (side by side:
        its (info, seconds) per pending spec); each manifest then records the group and the group's wall time, which
        the run's total counts once."""
        t0 = time.perf_counter()
        checked = [self._check(spec) for spec in specs]
        pending = [(spec, c) for spec, c in zip(specs, checked) if not isinstance(c, StageRecord)]
        for spec, (params, ins) in pending:
            self._begin(spec, params, ins)
        t_run = time.perf_counter()
        results = run_pending([spec for spec, _ in pending]) if pending else []
        group_s = time.perf_counter() - t_run
        done = iter([self._finish(spec, params, ins, info, seconds, t0, group, group_s)
                     for (spec, (params, ins)), (info, seconds) in zip(pending, results)])
        records = [c if isinstance(c, StageRecord) else next(done) for c in checked]
        self.records += records
        return records

    def _check(self, spec: "StageSpec") -> StageRecord | tuple[dict, dict]:
        """The skipped stage's record when its manifest matches, else its (params, input checksums) to run with."""
        t0 = time.perf_counter()
        params = json.loads(json.dumps(spec.params, sort_keys=True, default=str))  # as it will read back
        ins = self.checksums(spec.inputs)
        missing = [k for k, v in ins.items() if v is None]
        if missing:
            raise FileNotFoundError(f"stage {spec.name}: inputs {missing} do not exist (an earlier stage failed?)")
        old = _read_json(self.stages_dir / f"{spec.name}.json")
        if (old is not None and old.get("format") == STAGE_FORMAT and old.get("params") == params
                and old.get("inputs") == ins and old.get("outputs") == self.checksums(spec.outputs)):
            rec = StageRecord(spec.name, True, float(old.get("seconds", 0.0)), time.perf_counter() - t0,
                              old.get("commands", []), old.get("info", {}), old.get("group"),
                              old.get("group_seconds"))
            self.log(f"[{spec.name}] up to date (made in {rec.seconds:.1f} s), skipped")
            return rec
        return params, ins

    def _begin(self, spec: "StageSpec", params: dict, ins: dict) -> None:
        manifest_path = self.stages_dir / f"{spec.name}.json"
        attempt_path = self.stages_dir / f"{spec.name}.attempt.json"
        key = {"params": params, "inputs": ins}
        if _read_json(attempt_path) != key:  # a different attempt left these outputs: start clean
            for o in spec.outputs:
                _clear(o)
        write_json(attempt_path, key)
        if manifest_path.exists():
            manifest_path.unlink()
        self.log(f"[{spec.name}] running" + "".join(f"\n  {' '.join(c)}" for c in spec.commands or []))

    def _finish(self, spec: "StageSpec", params: dict, ins: dict, info: dict | None, seconds: float, t0: float,
                group: str | None, group_s: float) -> StageRecord:
        outs = self.checksums(spec.outputs)
        absent = [k for k, v in outs.items() if v is None]
        if absent:
            raise RuntimeError(f"stage {spec.name} finished without writing {absent}")
        group_seconds = group_s if group else None
        write_json(self.stages_dir / f"{spec.name}.json",
                   {"format": STAGE_FORMAT, "stage": spec.name, "params": params, "inputs": ins, "outputs": outs,
                    "seconds": seconds, "commands": spec.commands or [], "info": info or {}, "group": group,
                    "group_seconds": group_seconds, "finished_unix": time.time()})
        (self.stages_dir / f"{spec.name}.attempt.json").unlink(missing_ok=True)
        rec = StageRecord(spec.name, False, seconds, time.perf_counter() - t0, spec.commands or [], info or {},
                          group, group_seconds)
        self.log(f"[{spec.name}] done in {seconds:.1f} s" + (f" (beside the rest of {group})" if group else ""))
        return rec


@dataclass
class StageSpec:
    """One stage of `Run.stage_group`: what `Run.stage` takes. With a side-by-side runner `fn` must pickle (a
    module-level function or a functools.partial of one)."""

    name: str
    params: dict
    inputs: list[Output]
    outputs: list[Output]
    fn: Callable[[], dict | None]
    commands: list[list[str]] | None = None


def timed(fn: Callable[[], dict | None]) -> tuple[dict | None, float]:
    """(fn's info, its wall time): one stage's work, wherever it runs."""
    t0 = time.perf_counter()
    info = fn()
    return info, time.perf_counter() - t0


def one_after_another(specs: list[StageSpec]) -> list[tuple[dict | None, float]]:
    """Run the stages' work here, one after another (the ungrouped way)."""
    return [timed(spec.fn) for spec in specs]


def side_by_side(specs: list[StageSpec], workers: int) -> list[tuple[dict | None, float]]:
    """Run the stages' work in up to `workers` local processes at once (parallel's map; a failed stage is
    retried, then raised after the others finish)."""
    from parallel import Parallel, map_logs

    if len(specs) < 2 or workers < 2:
        return one_after_another(specs)
    return map_logs(timed, [spec.fn for spec in specs], [spec.name for spec in specs],
                    Parallel(workers=min(workers, len(specs))), desc="stages", unit="stage", progress=False)
