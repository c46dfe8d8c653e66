"""`drivever benchmark`: world -> dataset -> planners -> token cache -> DriveVer -> export -> INT8 -> plans ->
evaluation -> report (and the scene browser), resumable.

The benchmark is a list of steps, each a list of (stage, options) runs of the stages in stages/ (`steps`): a step
runs exactly what its recorded commands say (`drivever NAME ...`, generated from the options, paths relative to
the run folder), and it is skipped when its commands, inputs and outputs are unchanged (evaluation/stage_cache.py).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any, Callable

from evaluation.run_layout import (BENCHMARK_WORKERS, BLIND_PLANNERS, MODE_PLANNERS, PLANNERS, SCALES, SCENE_FILTERS,
                                   TEST_SPLIT, TRAIN_SPLIT, TRAINED_PLANNERS, UNFILTERED_PLANNERS, Paths, Scale)
from evaluation.stage_cache import Output, Run, StageRecord, StageSpec, side_by_side
from parallel import Parallel
from stages.argtypes import positive_int
from stages.flags import flag
from stages.parallel_flags import parallel_flags
from stages.stage import Stage


@dataclass(frozen=True)
class BenchmarkOptions:
    """The whole pipeline (world -> dataset -> planners -> DriveVer -> export -> INT8 -> evaluation -> report),
    resumable: a rerun skips every stage whose commands, inputs and outputs are unchanged."""

    out: Path = flag(help="run folder (data, dataset, checkpoints, ONNX, evaluation, report); resumed if it exists")
    scale: str = flag("full", "full: the benchmark; quickstart: <= 15 min on 2 cores; small: a few minutes (tests)",
                      choices=tuple(sorted(SCALES)))
    scene_filter: str | None = flag(
        None, "which scenes of navtrain and navtest the run uses: challenging = NAVSIM-style filtered splits "
        "(constant velocity fails, the human passes; NAVSIM's navtrain/navtest are such splits), all = every scene "
        "(default: the scale's: " + ", ".join(f"{n} {s.scene_filter}" for n, s in SCALES.items()) + ")",
        choices=SCENE_FILTERS)
    parallel: Parallel = parallel_flags(workers=BENCHMARK_WORKERS)
    seeds: int | None = flag(None, "DriveVer (direction) training seeds: the tables give the seed mean with an "
                                   "interval over scenes and seeds (default: the scale's: "
                                   + ", ".join(f"{n} {s.verifier_seeds}" for n, s in SCALES.items()) + ")",
                             parse=positive_int)
    results: Path | None = flag(None, "the results document to write (default RUN_DIR/report/results.md; "
                                      "docs/results.md regenerates the committed one); figures go beside it")
    progress: bool = flag(False, "progress bars for every stage", result=False)
    browser: bool = flag(True, "write the scene browser (RUN_DIR/browser/index.html; `drivever browse` writes it "
                               "later)", result=False)

    def __post_init__(self) -> None:
        if self.scale not in SCALES:
            raise ValueError(f"scale {self.scale!r} is not one of {sorted(SCALES)}")
        if self.scene_filter is not None and self.scene_filter not in SCENE_FILTERS:
            raise ValueError(f"scene_filter {self.scene_filter!r} is not one of {SCENE_FILTERS}")

    @property
    def filter(self) -> str:
        """The scene filter this run uses (the option, else the scale's)."""
        return self.scene_filter or SCALES[self.scale].scene_filter

    @property
    def seed_count(self) -> int:
        """DriveVer's training seeds in this run (the option, else the scale's)."""
        return self.seeds or SCALES[self.scale].verifier_seeds


# ------------------------------------------------------------------------------------------------ the steps


@dataclass(frozen=True)
class Step:
    """One resumable stage of a run: its (stage, options) runs, in order, and what it reads and writes.

    `info(results)` turns the runs' results into the stage record's info (a module-level function, so that a step
    pickles for the side-by-side runner); `group` names steps that run side by side."""

    name: str
    runs: tuple[tuple[Stage, Any], ...]
    inputs: tuple[Output, ...]
    outputs: tuple[Output, ...]
    info: Callable[[list], dict] | None = None
    group: str | None = None
    params: tuple[tuple[str, Any], ...] = ()  # besides the commands (e.g. the world generator's version)


def _run_step(step: Step) -> dict | None:
    results = [stage.run(options) for stage, options in step.runs]
    return step.info(results) if step.info is not None else None


def _world_info(data_root: Path, scene_filter: str, results: list[dict]) -> dict:
    """Per split: logs, scenes (all and kept by the run's filter), frames and wall time."""
    from scenes.scene_filters import resolve_scene_filter
    from scenes.world.generate import WORLD_VERSION

    info = {"world_version": WORLD_VERSION, "scene_filter": scene_filter}
    for s in results:
        kept = resolve_scene_filter(data_root, s["split"], scene_filter).tokens
        info[s["split"]] = {"logs": s["num_logs"], "scenes_all": s["num_scenes"], "frames": s["num_frames"],
                            "scenes": s["num_scenes"] if kept is None else len(kept), "wall_s": s["wall_s"]}
    return info


def _calibrate_info(results: list[dict]) -> dict:
    (r,) = results
    if not r.get("accepted"):
        return {"int8": False, "note": "no INT8 configuration passed calibration's accuracy check"}
    m = r["accepted"]["metrics"]
    return {"int8": True, "configuration": r["accepted"]["configuration"],
            "metrics": {k: m.get(k) for k in ("gate_agreement", "direction_cosine_mean", "confidence_mae",
                                              "refined_l2_mean_m")}}


def _first(results: list) -> dict:
    return results[0]


def steps(options: BenchmarkOptions, P: Paths) -> list[Step]:
    """Every step of a run, in order: what the benchmark runs is exactly this list."""
    from stages import (cache_tokens, calibrate, dataset, evaluate, export, train, train_planner, world)
    from dataset.config import DatasetConfig
    from models.options import PlannerTrainOptions, VerifierTrainOptions

    s: Scale = SCALES[options.scale]
    flt, par, quiet = options.filter, options.parallel, not options.progress
    data, ds_out = Output(P.data), Output(P.dataset, exclude=("token_cache", "timings"))
    tokens_out = Output(P.dataset / "token_cache")
    out: list[Step] = []

    out.append(Step("world", tuple(
        (world.STAGE, world.WorldOptions(out=P.data, split=split, logs=logs, seed=seed, image_size=s.image_size,
                                         tiny=s.tiny_world, scene_filter=flt != "all", parallel=par, quiet=quiet))
        for split, logs, seed in ((TRAIN_SPLIT, s.train_logs, s.train_seed), (TEST_SPLIT, s.test_logs, s.test_seed))),
        (), (data,), partial(_world_info, P.data, flt)))
    out.append(_anchors_step(P, s, quiet))

    cfg = DatasetConfig(n_candidates=s.n_candidates, n_half=s.n_half, state_clusters=s.state_clusters, seed=s.seed,
                        n_perturbed=s.n_perturbed)
    out.append(Step("dataset", ((dataset.STAGE, dataset.DatasetOptions(
        out=P.dataset, data=P.data, split=TRAIN_SPLIT, config=cfg, scene_filter=flt, parallel=par, quiet=quiet)),),
        (data,), (ds_out,)))

    epochs, recipes = dict(s.planner_epochs), dict(s.planner_recipes)
    for name in TRAINED_PLANNERS:  # ego-mlp first: mini-drivor may start from it
        prior = P.planner("ego-mlp") if name == "mini-drivor" and s.md_prior == "ego-mlp" else None
        r = recipes[name]
        loop = PlannerTrainOptions(epochs=epochs[name], seed=s.seed, warmup=r.warmup, grad_clip=r.grad_clip,
                                   loss=r.loss)
        opts = train_planner.TrainPlannerOptions(
            data=P.data, split=TRAIN_SPLIT, planner=name, out=P.planner(name), run_dir=P.work / f"planner-{name}",
            loop=loop, head_init_std=r.head_init_std, scene_filter=flt, ego_prior=prior, device="cpu", quiet=quiet)
        out.append(Step(f"planner-{name}", ((train_planner.STAGE, opts),),
                        (data,) + ((Output(prior),) if prior else ()), (Output(P.planner(name)),)))

    encoder = P.planner("mini-drivor")  # mini-drivor's frozen encoder is DriveVer's
    out.append(Step("tokens", ((cache_tokens.STAGE, cache_tokens.CacheTokensOptions(
        data=P.data, split=TRAIN_SPLIT, encoder=encoder, out=P.dataset, device="cpu", quiet=quiet)),),
        (ds_out, Output(encoder)), (tokens_out,)))
    out.append(_diffusion_step(P, s, flt, quiet, (data, ds_out, tokens_out, Output(encoder))))

    # DriveVer: the direction model with every seed, the residual ablation with the first. With 2+ workers the
    # trainings run side by side, one torch thread each (perf/verifier_side_by_side.py: on 2 cores two one-thread
    # trainings do about 1.5x the steps of one after another); alone, each follows the machine's load (0 = auto)
    together = par.workers >= 2
    trainings = [("direction", k) for k in range(options.seed_count)]
    trainings.insert(1, ("residual", 0))
    for target, k in trainings:
        opts = train.TrainOptions(dataset=P.dataset, out=P.verifier(target, k), encoder=encoder, target=target,
                                  loop=VerifierTrainOptions(epochs=s.verifier_epochs, batch_size=s.verifier_batch,
                                                            seed=s.seed + k),
                                  run_dir=P.work / _seeded(f"train-{target}", k), device="cpu",
                                  threads=1 if together else 0)
        out.append(Step(_seeded(f"train-{target}", k), ((train.STAGE, opts),), (ds_out, tokens_out, Output(encoder)),
                        (Output(opts.out),), group="verifiers" if together else None))

    for target, k in trainings:
        opts = export.ExportOptions(checkpoint=P.verifier(target, k), out=P.verifier_onnx(target, k))
        out.append(Step(_seeded(f"export-{target}", k), ((export.STAGE, opts),), (Output(opts.checkpoint),),
                        (Output(opts.out),)))

    calibrated = P.onnx / "calibrated"  # a copy of the FP32 export with the INT8 graphs (the export stays as it was)
    out.append(Step("calibrate", ((calibrate.STAGE, calibrate.CalibrateOptions(
        onnx=P.onnx / "direction", out=calibrated, data=P.data, split=TRAIN_SPLIT, samples=s.calib_samples,
        eval_samples=s.calib_eval_samples, threads=min(par.workers, 2), seed=s.seed, scene_filter=flt)),),
        (Output(P.onnx / "direction"), data), (Output(calibrated),), _calibrate_info))

    out.append(_plan_step("plan", P, P.plans, PLANNERS, flt, quiet, modes=True))
    out.append(Step("evaluate", ((evaluate.STAGE, evaluate.EvaluateOptions(
        data=P.data, split=TEST_SPLIT, plans=P.plans, planners=PLANNERS, direction=calibrated,
        residual=P.onnx / "residual", out=P.eval, evaluation=s.evaluation, scene_filter=flt, parallel=par,
        quiet=quiet)),), (data, Output(P.plans), Output(calibrated), Output(P.onnx / "residual")), (Output(P.eval),),
        _first))
    out.append(_native_modes_step(P, s, calibrated, flt, par, quiet))
    # DriveVer's other seeds on the same plans: the product path and the ablations the claim rests on (gate,
    # blank cameras); the sweeps, test-time scaling, INT8 and the residual target stay with the first seed
    seed_eval = replace(s.evaluation, thresholds=(), alphas=(), max_steps=1, best_of=1)
    for k in range(1, options.seed_count):
        direction = P.verifier_onnx("direction", k)
        out.append(Step(_seeded("evaluate", k), ((evaluate.STAGE, evaluate.EvaluateOptions(
            data=P.data, split=TEST_SPLIT, plans=P.plans, planners=PLANNERS, direction=direction,
            out=P.evaluation(k), evaluation=seed_eval, scene_filter=flt, parallel=par, quiet=quiet)),),
            (data, Output(P.plans), Output(direction)), (Output(P.evaluation(k)),), _first))

    if flt != "all":  # a filtered run's comparison on unfiltered navtest scenes: original vs + DriveVer (FP32, INT8)
        from evaluation.evaluate import EvalOptions

        unfiltered = "all"
        if s.unfiltered_logs:  # a fixed subset of the navtest logs, every scene of them
            from stages import scene_filter

            # outside data/: the world stage's output checksum covers data/, so a file written there would make a
            # finished run's world (and everything after it) stale on the next invocation
            sub = P.scene_filters / f"{TEST_SPLIT}-first-{s.unfiltered_logs}-logs.json"
            out.append(Step("unfiltered-logs", ((scene_filter.STAGE, scene_filter.SceneFilterOptions(
                data=P.data, split=TEST_SPLIT, first_logs=s.unfiltered_logs, out=sub, quiet=quiet)),),
                (data,), (Output(sub),)))
            unfiltered = str(sub)
        out.append(_plan_step("plan-all", P, P.plans_all, UNFILTERED_PLANNERS, unfiltered, quiet, modes=False))
        ev = EvalOptions(thresholds=(), alphas=(), max_steps=1, best_of=1, threads=s.evaluation.threads,
                         ablations=False)
        out.append(Step("evaluate-all", ((evaluate.STAGE, evaluate.EvaluateOptions(
            data=P.data, split=TEST_SPLIT, plans=P.plans_all, planners=UNFILTERED_PLANNERS, direction=calibrated,
            residual=P.onnx / "residual", out=P.eval_all, evaluation=ev, scene_filter=unfiltered, parallel=par,
            quiet=quiet)),), (data, Output(P.plans_all), Output(calibrated), Output(P.onnx / "residual")),
            (Output(P.eval_all),)))
    return out


def _seeded(name: str, k: int) -> str:
    """A step's name for DriveVer's k-th extra training seed (train-direction-s1, ...; the first keeps its name)."""
    return name if k == 0 else f"{name}-s{k}"


def _plan_step(name: str, P: Paths, plans_dir: Path, planners: tuple[str, ...], scene_filter: str,
               quiet: bool, modes: bool) -> Step:
    """`drivever plan` of every planner into PLANS_DIR/<planner>.npz: the trained ones from their checkpoints (and
    BLIND_PLANNERS fed blank cameras), constant velocity and the metric cache's agents built in; with `modes`, the
    MODE_PLANNERS' every mode (candidate 0, the top mode, is what the evaluation scores)."""
    from stages import plan

    trained = TRAINED_PLANNERS + MODE_PLANNERS
    runs = []
    for p in planners:
        source = BLIND_PLANNERS.get(p, p)
        planner = str(P.planner(source)) if source in trained else source
        runs.append((plan.STAGE, plan.PlanOptions(planner=planner, data=P.data, split=TEST_SPLIT,
                                                  out=plans_dir / f"{p}.npz", modes=modes and p in MODE_PLANNERS,
                                                  scene_filter=scene_filter, blank_cameras=p in BLIND_PLANNERS,
                                                  quiet=quiet)))
    checkpoints = sorted({BLIND_PLANNERS.get(p, p) for p in planners} & set(trained))
    return Step(name, tuple(runs), (Output(P.data),) + tuple(Output(P.planner(c)) for c in checkpoints),
                (Output(plans_dir),))


# ------------------------------------------------------------------------------------------------ mini-diffusion
# (issue 37) its anchors, its training on mini-drivor's frozen encoder, its native-mode evaluation; planned with the
# other planners by _plan_step


def _anchors_step(P: Paths, s: Scale, quiet: bool) -> Step:
    """`drivever anchors`: the scale's K k-means anchors of navtrain's human trajectories (and their picture)."""
    from stages import anchors

    return Step("anchors", ((anchors.STAGE, anchors.AnchorsOptions(
        data=P.data, out=P.anchors_file(), split=TRAIN_SPLIT, k=s.n_anchors, seed=s.seed, quiet=quiet)),),
        (Output(P.data),), (Output(P.anchors),))


def _diffusion_step(P: Paths, s: Scale, scene_filter: str, quiet: bool, inputs: tuple[Output, ...]) -> Step:
    """`drivever train-planner --planner mini-diffusion` on the run's anchors and mini-drivor's frozen encoder, its
    scene tokens read from the dataset's token cache of that encoder; the scale's epochs and diffusion recipe."""
    from models.planners.diffusion_config import DIFFUSION_KIND
    from stages import train_planner

    name = DIFFUSION_KIND
    opts = train_planner.TrainPlannerOptions(
        data=P.data, split=TRAIN_SPLIT, planner=name, out=P.planner(name), run_dir=P.work / f"planner-{name}",
        loop=s.diffusion_recipe.loop(epochs=dict(s.planner_epochs)[name], seed=s.seed),
        encoder=P.planner("mini-drivor"), anchors=P.anchors_file(), token_cache=P.dataset, scene_filter=scene_filter,
        device="cpu", quiet=quiet)
    return Step(f"planner-{name}", ((train_planner.STAGE, opts),), (*inputs, Output(P.anchors)),
                (Output(P.planner(name)),))


def _native_modes_step(P: Paths, s: Scale, direction: Path, scene_filter: str, par: Parallel, quiet: bool) -> Step:
    """`drivever evaluate-modes` of every MODE_PLANNERS planner's modes (plans/<planner>.npz) with DriveVer (FP32,
    the calibrated onnx_dir's): eval_modes/<planner>.npz."""
    from stages import evaluate_modes

    runs = tuple((evaluate_modes.STAGE, evaluate_modes.EvaluateModesOptions(
        data=P.data, split=TEST_SPLIT, plans=P.plans / f"{p}.npz", direction=direction,
        out=P.eval_modes / f"{p}.npz", threads=s.evaluation.threads, scene_filter=scene_filter, parallel=par,
        quiet=quiet)) for p in MODE_PLANNERS)
    return Step("evaluate-modes", runs, (Output(P.data), Output(P.plans), Output(direction)),
                (Output(P.eval_modes),), _first)


# ------------------------------------------------------------------------------------------------ running them


def _spec(run: Run, step: Step) -> StageSpec:
    commands = [stage.command_line(o, relative_to=run.dir) for stage, o in step.runs]
    params = {"commands": [stage.command_line(o, relative_to=run.dir, results_only=True) for stage, o in step.runs],
              **dict(step.params)}
    return StageSpec(step.name, params, list(step.inputs), list(step.outputs), partial(_run_step, step), commands)


def run_steps(run: Run, all_steps: list[Step], workers: int) -> dict[str, StageRecord]:
    """Run (or skip) every step in order, the steps of one group side by side; their records by name."""
    records: dict[str, StageRecord] = {}
    i = 0
    while i < len(all_steps):
        group = all_steps[i].group
        j = i + 1
        while group is not None and j < len(all_steps) and all_steps[j].group == group:
            j += 1
        specs = [_spec(run, st) for st in all_steps[i:j]]
        if group is None:
            (rec,) = [run.stage(sp.name, sp.params, sp.inputs, sp.outputs, sp.fn, sp.commands) for sp in specs]
            records[rec.name] = rec
        else:
            for rec in run.stage_group(group, specs, partial(side_by_side, workers=workers)):
                records[rec.name] = rec
        i = j
    return records


def run(options: BenchmarkOptions, log: Callable[[str], None] = print) -> dict:
    """Run (or resume) every step; returns {"records", "report", "browser"} (the report's tables, paths, timings;
    the scene browser's summary, None without the browser). No result depends on `options.parallel`."""
    from evaluation.report import build_report

    t_start = time.perf_counter()
    run_ = Run(options.out, log)
    P = Paths(run_.dir)
    scale = SCALES[options.scale]
    records = run_steps(run_, steps(options, P), options.parallel.workers)
    world_info = records["world"].info
    kept = {split: world_info.get(split, {}).get("scenes", 0) for split in (TRAIN_SPLIT, TEST_SPLIT)}
    if kept[TRAIN_SPLIT] < scale.min_train_scenes or kept[TEST_SPLIT] < scale.min_test_scenes:
        log(f"warning: {kept} scenes (scene filter {options.filter}), below the {scale.name} floor "
            f"({scale.min_train_scenes} / {scale.min_test_scenes})")

    # the report and the browser always run: they carry this invocation's command line and wall time
    t_report = time.perf_counter()
    stage = QUICKSTART if isinstance(options, QuickstartOptions) else STAGE
    report = build_report(P, scale, run_.records, records["calibrate"].info, records["evaluate"].info,
                          results=options.results, command_line=stage.command_line(options), started=t_start,
                          seeds=options.seed_count, log=log)
    log(f"[report] done in {time.perf_counter() - t_report:.1f} s; total {time.perf_counter() - t_start:.1f} s")
    site = None
    if options.browser:
        from stages.browse import BrowseOptions, run as browse

        site = browse(BrowseOptions(run_dir=run_.dir, out=run_.dir / "browser", workers=options.parallel.workers,
                                    quiet=not options.progress))
    return {"records": run_.records, "report": report, "browser": site}


def main(options: BenchmarkOptions) -> int:
    out = run(options)
    rep = out["report"]
    print()
    print(rep["scenes_text"])
    print("PDMS on navtest (%), DriveVer FP32 at the default gate; Δ in points with a 95% paired bootstrap CI:")
    print(rep["summary_text"])
    print()
    print("Latency:")
    print(rep["latency_text"])
    print()
    print(f"every table, ablation and figure: {rep['results']}  (wall time {rep['wall_s'] / 60:.1f} min)")
    if out["browser"]:
        print(f"scene browser: {out['browser']['out']}/index.html")
    return 0


@dataclass(frozen=True)
class QuickstartOptions(BenchmarkOptions):
    """The benchmark at the quickstart scale (<= 15 minutes on 2 CPU cores), in ./drivever-quickstart; prints the
    PDMS table."""

    out: Path = flag(Path("drivever-quickstart"), "run folder")
    scale: str = flag("quickstart", cli=False)


STAGE = Stage("benchmark", BenchmarkOptions, run, main)
QUICKSTART = Stage("quickstart", QuickstartOptions, run, main)
