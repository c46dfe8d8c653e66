"""`drivever benchmark`: world -> dataset -> planners -> DriveVer training -> export -> calibrate -> evaluate -> report.

Each stage is one call of that stage's importable function with its options dataclass (the same function its
`drivever` subcommand runs), wrapped in a resumable stage record (evaluation/stage_cache.py): a later run skips a
stage whose parameters, inputs and outputs are unchanged.
"""
from __future__ import annotations

import shutil
import time
from dataclasses import asdict
from functools import partial
from typing import Callable

from parallel import Parallel
from parallel.threads import AUTO
from evaluation.run_layout import (BLIND_PLANNERS, PLANNERS, SCALES, TEST_SPLIT, TRAIN_SPLIT, TRAINED_PLANNERS,
                                   UNFILTERED_PLANNERS, BenchmarkOptions, Paths)
from evaluation.stage_cache import Output, Run, StageRecord, StageSpec, side_by_side


def calibration_available() -> bool:
    try:
        import calibration.calibrate  # noqa: F401
    except ImportError:
        return False
    return True


def _call(stage: Callable, options) -> None:
    """Run a stage for its files (its return value is not a stage record's info)."""
    stage(options)


class _Pipeline:
    """The stages of one run, in order; each method runs (or skips) one stage and returns its record/outputs."""

    def __init__(self, options: BenchmarkOptions, log: Callable[[str], None]):
        self.options, self.scale = options, SCALES[options.scale]
        self.parallel: Parallel = options.parallel
        self.run = Run(options.out, log)
        self.P = Paths(self.run.dir)
        self.sc = self.scale.to_dict()
        self.quiet = not options.progress
        self.data_in = Output(self.P.data)
        self.ds_out = Output(self.P.dataset, exclude=("token_cache", "timings"))
        self.tok_out = Output(self.P.dataset / "token_cache")
        self.calibrated = self.P.onnx / "calibrated"
        self.filter = options.filter  # "all" or "challenging", for both splits

    def world(self) -> StageRecord:
        from stages.world import WorldOptions, run as build_world
        from scenes.world.generate import WORLD_VERSION

        scale, P = self.scale, self.P
        splits = ((TRAIN_SPLIT, scale.train_logs, scale.train_seed), (TEST_SPLIT, scale.test_logs, scale.test_seed))

        filtered = self.filter != "all"

        def world():
            from scenes.scene_filters import resolve_scene_filter

            info = {"world_version": WORLD_VERSION, "scene_filter": self.filter}
            for split, logs, seed in splits:
                s = build_world(WorldOptions(out=P.data, split=split, logs=logs, seed=seed,
                                             image_size=scale.image_size, tiny=scale.tiny_world, scene_filter=filtered,
                                             parallel=self.parallel, quiet=self.quiet))
                kept = resolve_scene_filter(P.data, split, self.filter).tokens
                info[split] = {"logs": s["num_logs"], "scenes_all": s["num_scenes"], "frames": s["num_frames"],
                               "scenes": s["num_scenes"] if kept is None else len(kept), "wall_s": s["wall_s"]}
            return info

        w, h = scale.image_size
        cmd = (["drivever", "world", "--out", "DATA", "--split", "navtrain|navtest", "--logs",
                f"{scale.train_logs}|{scale.test_logs}", "--seed", f"{scale.train_seed}|{scale.test_seed}",
                "--image-size", f"{w}x{h}"] + ([] if filtered else ["--no-scene-filter"]) +
               (["--tiny"] if scale.tiny_world else []))
        params = {k: self.sc[k] for k in ("train_logs", "test_logs", "image_size", "tiny_world", "train_seed",
                                          "test_seed")}
        rec = self.run.stage("world", {**params, "scene_filter": self.filter},
                             [], [Output(P.data)], world, cmd)
        counts = {s: rec.info.get(s, {}).get("scenes", 0) for s in (TRAIN_SPLIT, TEST_SPLIT)}
        if counts[TRAIN_SPLIT] < scale.min_train_scenes or counts[TEST_SPLIT] < scale.min_test_scenes:
            self.run.log(f"warning: {counts} scenes (scene filter {self.filter}), below the {scale.name} floor "
                         f"({scale.min_train_scenes} / {scale.min_test_scenes})")
        return rec

    def dataset(self) -> StageRecord:
        from dataset.dataset_commands import DatasetOptions, build_dataset

        s = self.scale
        opts = DatasetOptions(data=self.P.data, split=TRAIN_SPLIT, out=self.P.dataset, n_candidates=s.n_candidates,
                              n_half=s.n_half, state_clusters=s.state_clusters, seed=s.seed, scene_filter=self.filter,
                              n_perturbed=s.n_perturbed, parallel=self.parallel, quiet=self.quiet)
        params = {k: self.sc[k] for k in ("n_candidates", "n_half", "state_clusters", "seed", "n_perturbed")}
        return self.run.stage("dataset", {**params, "scene_filter": self.filter},
                              [self.data_in], [self.ds_out], lambda: _call(build_dataset, opts),
                              ["drivever", "dataset", "--data", str(self.P.data), "--split", TRAIN_SPLIT, "--out",
                               str(self.P.dataset), "--n-candidates", str(s.n_candidates), "--n-half", str(s.n_half),
                               "--state-clusters", str(s.state_clusters), "--seed", str(s.seed),
                               "--scene-filter", self.filter] +
                              (["--n-perturbed", str(s.n_perturbed)] if s.n_perturbed else []))

    def planners(self) -> None:
        from models.options import TrainPlannerOptions
        from models.stages import train_planner

        epochs, recipes = dict(self.scale.planner_epochs), dict(self.scale.planner_recipes)
        for name in TRAINED_PLANNERS:  # ego-mlp first: mini-drivor may start from it
            prior = self.P.planner("ego-mlp") if name == "mini-drivor" and self.scale.md_prior == "ego-mlp" else None
            opts = TrainPlannerOptions(data=self.P.data, split=TRAIN_SPLIT, planner=name, out=self.P.planner(name),
                                       run_dir=self.P.work / f"planner-{name}", epochs=epochs[name],
                                       seed=self.scale.seed, scene_filter=self.filter, ego_prior=prior, device="cpu",
                                       quiet=self.quiet, **asdict(recipes[name]))
            params = {"epochs": epochs[name], "seed": self.scale.seed, "scene_filter": self.filter,
                      "recipe": asdict(recipes[name]), **({"ego_prior": "ego-mlp"} if prior else {})}
            self.run.stage(f"planner-{name}", params, [self.data_in] + ([Output(prior)] if prior else []),
                           [Output(self.P.planner(name))], lambda opts=opts: _call(train_planner, opts),
                           ["drivever", "train-planner", "--data", str(self.P.data), "--split", TRAIN_SPLIT,
                            "--planner", name, "--out", str(opts.out), "--run-dir", str(opts.run_dir), "--epochs",
                            str(opts.epochs), "--seed", str(opts.seed), "--scene-filter", self.filter,
                            "--device", "cpu", *recipes[name].args()] + (["--ego-prior", str(prior)] if prior else []))

    def tokens(self) -> None:
        from models.options import CacheTokensOptions
        from models.stages import cache_tokens

        encoder = self.P.planner("mini-drivor")  # mini-drivor's frozen encoder is DriveVer's
        opts = CacheTokensOptions(data=self.P.data, split=TRAIN_SPLIT, encoder=encoder, out=self.P.dataset,
                                  device="cpu", quiet=self.quiet)
        self.run.stage("tokens", {}, [self.ds_out, Output(encoder)], [self.tok_out], lambda: _call(cache_tokens, opts),
                       ["drivever", "cache-tokens", "--data", str(self.P.data), "--split", TRAIN_SPLIT, "--encoder",
                        str(encoder), "--out", str(self.P.dataset), "--device", "cpu"])

    def verifiers(self) -> None:
        """DriveVer: direction (cosine, the paper's) and residual (L1, the ablation). With 2+ workers the two train
        side by side, one torch thread each (perf/verifier_side_by_side.py: on 2 cores two one-thread trainings do
        about 1.5x the steps of one after another with two threads each); alone, each follows the machine's load."""
        from models.options import TrainOptions
        from models.stages import train_verifier

        s, encoder = self.scale, self.P.planner("mini-drivor")
        together = self.parallel.workers >= 2
        specs = []
        for target in ("direction", "residual"):
            opts = TrainOptions(dataset=self.P.dataset, out=self.P.verifier(target), encoder=encoder, target=target,
                                epochs=s.verifier_epochs, batch_size=s.verifier_batch, seed=s.seed,
                                run_dir=self.P.work / f"train-{target}", device="cpu", threads=1 if together else AUTO)
            specs.append(StageSpec(
                f"train-{target}", {"epochs": s.verifier_epochs, "batch": s.verifier_batch, "seed": s.seed,
                                    "target": target},
                [self.ds_out, self.tok_out, Output(encoder)], [Output(opts.out)], partial(_call, train_verifier, opts),
                ["drivever", "train", "--dataset", str(self.P.dataset), "--out", str(opts.out), "--encoder",
                 str(encoder), "--target", target, "--epochs", str(opts.epochs), "--batch-size", str(opts.batch_size),
                 "--seed", str(opts.seed), "--run-dir", str(opts.run_dir), "--device", "cpu"] +
                (["--threads", "1"] if together else [])))
        if together:
            self.run.stage_group("verifiers", specs, lambda pending: side_by_side(pending, workers=2))
        else:
            for spec in specs:
                self.run.stage(spec.name, spec.params, spec.inputs, spec.outputs, spec.fn, spec.command)

    def export(self) -> None:
        from export.to_onnx import ExportOptions, export_onnx

        for target in ("direction", "residual"):
            opts = ExportOptions(checkpoint=self.P.verifier(target), out=self.P.onnx / target)
            self.run.stage(f"export-{target}", {}, [Output(opts.checkpoint)], [Output(opts.out)],
                           lambda opts=opts: _call(export_onnx, opts),
                           ["python", "export/to_onnx.py", "--checkpoint", str(opts.checkpoint), "--out",
                            str(opts.out)])

    def calibrate(self) -> StageRecord:
        """INT8 calibration on navtrain, in a copy of the FP32 onnx_dir (so the export stays as it was)."""
        s, P, calibrated = self.scale, self.P, self.calibrated
        available = calibration_available()

        def calibrate_stage():
            shutil.copytree(P.onnx / "direction", calibrated, dirs_exist_ok=True)
            if not available:
                (calibrated / "INT8_SKIPPED.txt").write_text("calibration/ is not available in this checkout\n")
                return {"int8": False, "note": "calibration/ is not available"}
            from calibration.commands import CalibrateOptions, calibrate

            try:
                r = calibrate(CalibrateOptions(onnx=calibrated, data=P.data, split=TRAIN_SPLIT, samples=s.calib_samples,
                                               eval_samples=s.calib_eval_samples,
                                               threads=min(self.parallel.workers, 2), seed=s.seed,
                                               scene_filter=self.filter, log=lambda m: None))
            except (ValueError, RuntimeError) as e:  # recorded: the INT8 rows are then left out with this note
                (calibrated / "INT8_SKIPPED.txt").write_text(f"calibration failed: {e}\n")
                return {"int8": False, "note": f"calibration failed: {e}"}
            if not r.get("accepted"):
                (calibrated / "INT8_SKIPPED.txt").write_text("no INT8 configuration passed the accuracy check\n")
                return {"int8": False, "note": "no INT8 configuration passed calibration's accuracy check"}
            return {"int8": True, "configuration": r["accepted"]["configuration"],
                    "metrics": {k: r["accepted"]["metrics"].get(k) for k in
                                ("gate_agreement", "direction_cosine_mean", "confidence_mae", "refined_l2_mean_m")}}

        return self.run.stage("calibrate", {"available": available, "samples": s.calib_samples,
                                            "eval_samples": s.calib_eval_samples, "seed": s.seed,
                                            "scene_filter": self.filter},
                              [Output(P.onnx / "direction"), self.data_in], [Output(calibrated)], calibrate_stage,
                              ["drivever", "calibrate", "--onnx", str(calibrated), "--data", str(P.data), "--split",
                               TRAIN_SPLIT, "--samples", str(s.calib_samples), "--scene-filter", self.filter])

    def plan(self) -> None:
        """Plans of every base planner on navtest."""
        from evaluation.planners import plan_all

        P = self.P
        self.run.stage("plan", {"planners": list(PLANNERS), "scene_filter": self.filter},
                       [self.data_in] + [Output(P.planner(n)) for n in TRAINED_PLANNERS], [Output(P.plans)],
                       lambda: plan_all(P.data, TEST_SPLIT, {n: P.planner(n) for n in TRAINED_PLANNERS}, P.plans,
                                        progress=self.options.progress, scene_filter=self.filter,
                                        blind=BLIND_PLANNERS),
                       ["drivever", "plan", "--planner", "P.pt|constant-velocity", "--data", str(P.data), "--split",
                        TEST_SPLIT, "--scene-filter", self.filter, "--out", "PLANS.npz"])

    def evaluate(self) -> StageRecord:
        """Every planner x every verifier variant, scored."""
        from evaluation.evaluate import EVENTS, EvaluateOptions, evaluate

        P = self.P
        opts = EvaluateOptions(data=P.data, split=TEST_SPLIT, plans=P.plans, planners=PLANNERS,
                               direction=self.calibrated, residual=P.onnx / "residual", out=P.eval,
                               evaluation=self.scale.evaluation, scene_filter=self.filter, parallel=self.parallel,
                               progress=self.options.progress)
        return self.run.stage("evaluate", {"evaluation": self.scale.evaluation.to_dict(), "planners": list(PLANNERS),
                                           "events": list(EVENTS), "scene_filter": self.filter},
                              [self.data_in, Output(P.plans), Output(self.calibrated), Output(P.onnx / "residual")],
                              [Output(P.eval)], lambda: evaluate(opts))

    def unfiltered(self) -> None:
        """A filtered run's comparison on every navtest scene: the plans, then original vs + DriveVer (FP32, INT8)
        of UNFILTERED_PLANNERS (no sweeps, no test-time scaling)."""
        from evaluation.evaluate import EvalOptions, EvaluateOptions, evaluate
        from evaluation.planners import plan_all

        if self.filter == "all":
            return
        P = self.P
        self.run.stage("plan-all", {"planners": list(UNFILTERED_PLANNERS), "scene_filter": "all"},
                       [self.data_in] + [Output(P.planner(n)) for n in TRAINED_PLANNERS], [Output(P.plans_all)],
                       lambda: plan_all(P.data, TEST_SPLIT, {n: P.planner(n) for n in TRAINED_PLANNERS}, P.plans_all,
                                        progress=self.options.progress, scene_filter="all",
                                        agents=tuple(a for a in ("pdm-closed", "human") if a in UNFILTERED_PLANNERS)),
                       ["drivever", "plan", "--planner", "P.pt|constant-velocity", "--data", str(P.data), "--split",
                        TEST_SPLIT, "--scene-filter", "all", "--out", "PLANS.npz"])
        ev = EvalOptions(thresholds=(), alphas=(), max_steps=1, best_of=1, threads=self.scale.evaluation.threads,
                         ablations=False)
        opts = EvaluateOptions(data=P.data, split=TEST_SPLIT, plans=P.plans_all, planners=UNFILTERED_PLANNERS,
                               direction=self.calibrated, residual=P.onnx / "residual", out=P.eval_all,
                               evaluation=ev, scene_filter="all", parallel=self.parallel,
                               progress=self.options.progress)
        self.run.stage("evaluate-all", {"evaluation": ev.to_dict(), "planners": list(UNFILTERED_PLANNERS),
                                        "scene_filter": "all"},
                       [self.data_in, Output(P.plans_all), Output(self.calibrated), Output(P.onnx / "residual")],
                       [Output(P.eval_all)], lambda: evaluate(opts))


def run_benchmark(options: BenchmarkOptions, log: Callable[[str], None] = print) -> dict:
    """Run (or resume) every stage; returns {"records", "report", "browser"} (the report's tables, paths, timings;
    the scene browser's summary, None with browser=False). No result depends on `options.parallel`."""
    from evaluation.report import build_report

    t_start = time.perf_counter()
    p = _Pipeline(options, log)
    p.world()
    p.dataset()
    p.planners()
    p.tokens()
    p.verifiers()
    p.export()
    calib_rec = p.calibrate()
    p.plan()
    eval_rec = p.evaluate()
    p.unfiltered()

    # the report and the browser always run: they carry this invocation's command line and wall time
    t_report = time.perf_counter()
    report = build_report(p.P, p.scale, p.run.records, calib_rec.info, eval_rec.info, results=options.results,
                          command_line=list(options.command_line) or None,
                          wall_s_before_report=time.perf_counter() - t_start, started=t_start, log=log)
    log(f"[report] done in {time.perf_counter() - t_report:.1f} s; total {time.perf_counter() - t_start:.1f} s")
    site = None
    if options.browser:
        from browser.commands import BrowseOptions, browse

        site = browse(BrowseOptions(run_dir=p.run.dir, out=p.run.dir / "browser", workers=p.parallel.workers,
                                    quiet=p.quiet))
    return {"records": p.run.records, "report": report, "browser": site}


