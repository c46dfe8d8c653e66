"""`drivever benchmark`: world -> dataset -> planners -> DriveVer training -> export -> calibrate -> evaluate -> report.

Every stage writes a small manifest `RUN_DIR/stages/<stage>.json` with its parameters, the sha256 of its inputs
and of its outputs, and its wall time. A later run skips the stage when the manifest's parameters and input
checksums equal the current ones and every output still has its recorded checksum; otherwise the stage runs
again (its outputs are cleared first unless an interrupted attempt with the same parameters and inputs left
them, in which case the stage's own resume picks them up). The manifest is written last and atomically, so a
stage is done exactly when its manifest says so.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

from drivever.parallel import Parallel
from evaluation.evaluate import EvalOptions
from runtime.manifest import sha256_file

STAGE_FORMAT = "drivever-benchmark-stage/1"
PLANNERS = ("constant-velocity", "ego-mlp", "mini-drivor", "pdm-closed", "human")
TRAINED_PLANNERS = ("ego-mlp", "mini-drivor")
TRAIN_SPLIT, TEST_SPLIT = "navtrain", "navtest"


# ------------------------------------------------------------------------------------------------ scales


@dataclass(frozen=True)
class Scale:
    """Everything a benchmark run depends on besides the code (stored in every stage's parameters)."""

    name: str
    train_logs: int  # navtrain logs (seed train_seed)
    test_logs: int  # navtest logs (seed test_seed): other seed, other log names, so disjoint from navtrain
    image_size: tuple[int, int]  # (W, H) [px] of the rendered cameras
    tiny_world: bool  # WorldConfig.tiny(): 15-16 frames per log (tests)
    n_candidates: int  # dataset: N_c retrieved and scored per scene
    n_half: int  # dataset: N_half sampled per side
    state_clusters: int  # dataset: k-means clusters per command
    planner_epochs: tuple[tuple[str, int], ...]  # (planner, epochs) of the trained base planners
    verifier_epochs: int  # DriveVer epochs (both targets)
    verifier_batch: int  # DriveVer scenes per step
    calib_samples: int  # INT8 calibration scenes (navtrain)
    calib_eval_samples: int  # held-out navtrain scenes the calibration checks INT8 against FP32 on
    evaluation: EvalOptions = EvalOptions()
    bootstrap: int = 2000  # resamples per interval
    figure_scenes: int = 3  # qualitative BEV figures
    train_seed: int = 0
    test_seed: int = 1
    seed: int = 0  # dataset, training, bootstrap
    min_train_scenes: int = 0  # the benchmark's floor (checked after the world stage; 0 = none)
    min_test_scenes: int = 0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["image_size"] = list(self.image_size)
        d["planner_epochs"] = dict(self.planner_epochs)
        return d


SCALES = {
    # end to end in a few minutes: the test
    "small": Scale("small", train_logs=3, test_logs=2, image_size=(64, 36), tiny_world=True, n_candidates=4,
                   n_half=2, state_clusters=1, planner_epochs=(("ego-mlp", 1), ("mini-drivor", 1)),
                   verifier_epochs=1, verifier_batch=8, calib_samples=3, calib_eval_samples=2,
                   evaluation=EvalOptions(thresholds=(0.0, 0.5, 0.75, 0.9), alphas=(0.25, 0.5, 1.0), max_steps=2,
                                          best_of=4),
                   bootstrap=200, figure_scenes=1),
    # a fresh machine, 2 CPU cores, <= 15 minutes (5-9 min measured on an idle 2-core VM)
    "quickstart": Scale("quickstart", train_logs=32, test_logs=10, image_size=(320, 180), tiny_world=False,
                        n_candidates=32, n_half=4, state_clusters=4,
                        planner_epochs=(("ego-mlp", 20), ("mini-drivor", 10)), verifier_epochs=12,
                        verifier_batch=16, calib_samples=16, calib_eval_samples=16),
    # the benchmark: >= 2,000 navtrain and >= 500 navtest scenes (about 14 navtrain / 17 navtest scenes per log;
    # 320x180 cameras, since the tiny encoder reads 196x112)
    "full": Scale("full", train_logs=150, test_logs=34, image_size=(320, 180), tiny_world=False,
                  n_candidates=64, n_half=8, state_clusters=8,
                  planner_epochs=(("ego-mlp", 30), ("mini-drivor", 12)), verifier_epochs=15, verifier_batch=32,
                  calib_samples=32, calib_eval_samples=64, min_train_scenes=2000, min_test_scenes=500),
}


# ------------------------------------------------------------------------------------------------ checksums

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


# ------------------------------------------------------------------------------------------------ stages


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


def _write_json(path: Path, obj) -> None:
    from scenes.atomic import atomic_open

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
        _write_json(attempt_path, key)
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
        _write_json(manifest_path, {"format": STAGE_FORMAT, "stage": name, "params": params, "inputs": ins,
                                    "outputs": outs, "seconds": seconds, "command": command or [], "info": info,
                                    "finished_unix": time.time()})
        attempt_path.unlink(missing_ok=True)
        rec = StageRecord(name, False, seconds, time.perf_counter() - t0, command or [], info)
        self.log(f"[{name}] done in {seconds:.1f} s")
        self.records.append(rec)
        return rec


def _cli(add: Callable, main: Callable, argv: list[str]) -> None:
    """Run a `drivever` subcommand in this process, exactly as the command line parses it.

    Process-wide torch state a subcommand sets for itself (`set_grad_enabled(False)` in cache-tokens / plan) is
    restored afterwards, as if each had run in its own process."""
    import torch

    args = add(argparse.ArgumentParser()).parse_args(argv)
    grad, threads = torch.is_grad_enabled(), torch.get_num_threads()
    try:
        rc = main(args)
    finally:
        torch.set_grad_enabled(grad)
        torch.set_num_threads(threads)
    if rc:
        raise RuntimeError(f"subcommand {argv[:1]} exited with {rc}")


# ------------------------------------------------------------------------------------------------ the pipeline


@dataclass
class Paths:
    root: Path

    def __post_init__(self):
        r = self.root
        self.data = r / "data"
        self.dataset = r / "dataset"
        self.planners = r / "planners"
        self.work = r / "work"
        self.verifiers = r / "verifiers"
        self.onnx = r / "onnx"
        self.plans = r / "plans"
        self.eval = r / "eval"
        self.report = r / "report"

    def planner(self, name: str) -> Path:
        return self.planners / f"{name}.pt"

    def verifier(self, target: str) -> Path:
        return self.verifiers / f"{target}.pt"


def calibration_available() -> bool:
    try:
        from calibration.calibrate import calibrate  # noqa: F401
    except ImportError:
        return False
    return True


def run_benchmark(run_dir: str | os.PathLike, scale: Scale, workers: int = 2, results: str | os.PathLike | None = None,
                  command_line: list[str] | None = None, progress: bool = False,
                  log: Callable[[str], None] = print, parallel: Parallel | None = None, browser: bool = True) -> dict:
    """Run (or resume) every stage; returns {"records", "report", "browser"} (the report's tables, paths, timings;
    the scene browser's summary, None with browser=False).

    parallel: the backend of world, dataset and scoring (default: local processes, `workers` of them); the token
    cache and the verifier run in this process. No result depends on it.
    """
    parallel = parallel or Parallel(workers=workers)
    workers = parallel.workers
    par_argv = ["--workers", str(workers), "--backend", parallel.backend, "--max-retries", str(parallel.max_retries)]
    par_argv += ["--ray-address", parallel.ray_address] if parallel.ray_address else []
    t_start = time.perf_counter()
    run = Run(run_dir, log)
    P = Paths(run.dir)
    sc = scale.to_dict()
    quiet = [] if progress else ["--quiet"]

    # 1. world -----------------------------------------------------------------------------------------------
    def world():
        from scenes.world.generate import WORLD_VERSION, WorldConfig, generate_split
        from scoring.pdm_closed import add_pdm_closed_reference

        cfg = WorldConfig.tiny() if scale.tiny_world else WorldConfig()
        info = {"world_version": WORLD_VERSION}
        for split, logs, seed in ((TRAIN_SPLIT, scale.train_logs, scale.train_seed),
                                  (TEST_SPLIT, scale.test_logs, scale.test_seed)):
            s = generate_split(P.data, split, num_logs=logs, seed=seed, image_size=scale.image_size, parallel=parallel,
                               progress=progress, finalize_cache=add_pdm_closed_reference, config=cfg)
            _write_json(P.data / f"world_summary_{split}.json", s)
            info[split] = {"logs": s["num_logs"], "scenes": s["num_scenes"], "frames": s["num_frames"],
                           "wall_s": s["wall_s"]}
        return info

    w, h = scale.image_size
    world_cmd = (["drivever", "world", "--out", "DATA", "--split", "navtrain|navtest", "--logs",
                  f"{scale.train_logs}|{scale.test_logs}", "--seed", f"{scale.train_seed}|{scale.test_seed}",
                  "--image-size", f"{w}x{h}"] + (["(WorldConfig.tiny)"] if scale.tiny_world else []))
    rec = run.stage("world", {k: sc[k] for k in ("train_logs", "test_logs", "image_size", "tiny_world", "train_seed",
                                                 "test_seed")},
                    [], [Output(P.data)], world, world_cmd)
    counts = {s: rec.info.get(s, {}).get("scenes", 0) for s in (TRAIN_SPLIT, TEST_SPLIT)}
    if counts[TRAIN_SPLIT] < scale.min_train_scenes or counts[TEST_SPLIT] < scale.min_test_scenes:
        log(f"warning: {counts} scenes, below the {scale.name} floor ({scale.min_train_scenes} / "
            f"{scale.min_test_scenes})")
    data_in = Output(P.data)

    # 2. verification dataset (navtrain) ---------------------------------------------------------------------
    from dataset.dataset_commands import add_dataset_arguments, main_dataset

    ds_argv = ["--data", str(P.data), "--split", TRAIN_SPLIT, "--out", str(P.dataset), "--n-candidates",
               str(scale.n_candidates), "--n-half", str(scale.n_half), "--state-clusters", str(scale.state_clusters),
               "--seed", str(scale.seed)] + par_argv + quiet
    ds_out = Output(P.dataset, exclude=("token_cache", "timings"))
    run.stage("dataset", {k: sc[k] for k in ("n_candidates", "n_half", "state_clusters", "seed")}, [data_in],
              [ds_out], lambda: _cli(add_dataset_arguments, main_dataset, ds_argv), ["drivever", "dataset"] + ds_argv)

    # 3. base planners (navtrain) ----------------------------------------------------------------------------
    from models.commands import add_train_planner_arguments, main_train_planner

    epochs = dict(scale.planner_epochs)
    for name in TRAINED_PLANNERS:
        argv = ["--data", str(P.data), "--split", TRAIN_SPLIT, "--planner", name, "--out", str(P.planner(name)),
                "--run-dir", str(P.work / f"planner-{name}"), "--epochs", str(epochs[name]), "--seed",
                str(scale.seed), "--device", "cpu"] + quiet
        run.stage(f"planner-{name}", {"epochs": epochs[name], "seed": scale.seed}, [data_in],
                  [Output(P.planner(name))],
                  lambda argv=argv: _cli(add_train_planner_arguments, main_train_planner, argv),
                  ["drivever", "train-planner"] + argv)

    # 4. token cache: mini-drivor's frozen encoder is DriveVer's ------------------------------------------------
    from models.commands import add_cache_tokens_arguments, add_train_arguments, main_cache_tokens, main_train

    tok_argv = ["--data", str(P.data), "--split", TRAIN_SPLIT, "--encoder", str(P.planner("mini-drivor")),
                "--out", str(P.dataset), "--device", "cpu"] + quiet
    tok_out = Output(P.dataset / "token_cache")
    run.stage("tokens", {}, [ds_out, Output(P.planner("mini-drivor"))], [tok_out],
              lambda: _cli(add_cache_tokens_arguments, main_cache_tokens, tok_argv),
              ["drivever", "cache-tokens"] + tok_argv)

    # 5. DriveVer: direction (cosine, the paper's) and residual (L1, the ablation) ---------------------------
    for target in ("direction", "residual"):
        argv = ["--dataset", str(P.dataset), "--out", str(P.verifier(target)), "--encoder",
                str(P.planner("mini-drivor")), "--target", target, "--epochs", str(scale.verifier_epochs),
                "--batch-size", str(scale.verifier_batch), "--seed", str(scale.seed), "--run-dir",
                str(P.work / f"train-{target}"), "--device", "cpu"]
        run.stage(f"train-{target}", {"epochs": scale.verifier_epochs, "batch": scale.verifier_batch,
                                      "seed": scale.seed, "target": target},
                  [ds_out, tok_out, Output(P.planner("mini-drivor"))], [Output(P.verifier(target))],
                  lambda argv=argv: _cli(add_train_arguments, main_train, argv), ["drivever", "train"] + argv)

    # 6. export ------------------------------------------------------------------------------------------------
    for target in ("direction", "residual"):
        def export(target=target):
            from export.onnx_export import export_onnx

            export_onnx(P.verifier(target), P.onnx / target, None, log=lambda m: None)

        run.stage(f"export-{target}", {}, [Output(P.verifier(target))], [Output(P.onnx / target)], export,
                  ["python", "export/to_onnx.py", "--checkpoint", str(P.verifier(target)), "--out",
                   str(P.onnx / target)])

    # 7. INT8 calibration on navtrain (a copy of the FP32 onnx_dir, so the export stays as it was) ----------------
    have_calib = calibration_available()
    calibrated = P.onnx / "calibrated"

    def calibrate_stage():
        shutil.copytree(P.onnx / "direction", calibrated, dirs_exist_ok=True)
        if not have_calib:
            (calibrated / "INT8_SKIPPED.txt").write_text("calibration/ is not available in this checkout\n")
            return {"int8": False, "note": "calibration/ is not available"}
        from calibration.calibrate import calibrate

        try:
            r = calibrate(calibrated, P.data, TRAIN_SPLIT, samples=scale.calib_samples,
                          eval_samples=scale.calib_eval_samples, threads=min(workers, 2), seed=scale.seed,
                          log=lambda m: None)
        except (ValueError, RuntimeError) as e:  # record it: the INT8 rows are then left out with this note
            (calibrated / "INT8_SKIPPED.txt").write_text(f"calibration failed: {e}\n")
            return {"int8": False, "note": f"calibration failed: {e}"}
        if not r.get("accepted"):
            (calibrated / "INT8_SKIPPED.txt").write_text("no INT8 configuration passed the accuracy check\n")
            return {"int8": False, "note": "no INT8 configuration passed calibration's accuracy check"}
        return {"int8": True, "configuration": r["accepted"]["configuration"],
                "metrics": {k: r["accepted"]["metrics"].get(k) for k in
                            ("gate_agreement", "direction_cosine_mean", "confidence_mae", "refined_l2_mean_m")}}

    calib_rec = run.stage("calibrate", {"available": have_calib, "samples": scale.calib_samples,
                                        "eval_samples": scale.calib_eval_samples, "seed": scale.seed},
                          [Output(P.onnx / "direction"), data_in], [Output(calibrated)], calibrate_stage,
                          ["drivever", "calibrate", "--onnx", str(calibrated), "--data", str(P.data), "--split",
                           TRAIN_SPLIT, "--samples", str(scale.calib_samples)])

    # 8. plans of every base planner on navtest ------------------------------------------------------------------
    def plan_stage():
        from evaluation.planners import plan_all

        return plan_all(P.data, TEST_SPLIT, {n: P.planner(n) for n in TRAINED_PLANNERS}, P.plans, progress=progress)

    run.stage("plan", {"planners": list(PLANNERS)}, [data_in] + [Output(P.planner(n)) for n in TRAINED_PLANNERS],
              [Output(P.plans)], plan_stage, ["drivever", "plan", "--planner", "P.pt|constant-velocity", "--data",
                                              str(P.data), "--split", TEST_SPLIT, "--out", "PLANS.npz"])

    # 9. evaluate: verifier variants and scores ------------------------------------------------------------------
    def eval_stage():
        from evaluation.evaluate import evaluate_split

        return evaluate_split(P.data, TEST_SPLIT, P.plans, PLANNERS, calibrated, P.onnx / "residual", P.eval,
                              scale.evaluation, progress=progress, parallel=parallel)

    from evaluation.evaluate import EVENTS

    eval_rec = run.stage("evaluate", {"evaluation": scale.evaluation.to_dict(), "planners": list(PLANNERS),
                                      "events": list(EVENTS)},
                         [data_in, Output(P.plans), Output(calibrated), Output(P.onnx / "residual")],
                         [Output(P.eval)], eval_stage)

    # 10. report (always: it carries this invocation's command line and wall time) -----------------------------
    from evaluation.report import build_report

    t_report = time.perf_counter()
    report = build_report(P, scale, run.records, calib_rec.info, eval_rec.info, results=results,
                          command_line=command_line, wall_s_before_report=time.perf_counter() - t_start,
                          started=t_start, log=log)
    log(f"[report] done in {time.perf_counter() - t_report:.1f} s; total {time.perf_counter() - t_start:.1f} s")

    # 11. the scene browser (always, like the report; `drivever browse` writes it alone) -------------------------
    site = None
    if browser:
        from browser.site import build_site

        site = build_site(run.dir, run.dir / "browser", progress=progress, log=log, workers=workers)
    return {"records": run.records, "report": report, "browser": site}
