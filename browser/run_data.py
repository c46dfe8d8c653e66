"""A benchmark run folder as the scene browser reads it: the test split's scenes and every planner's evaluation.

Each part comes from one stage of `drivever benchmark` (evaluation/pipeline.py); when a part is missing the error
names the stage that writes it, so the user knows what to run.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evaluation.evaluate import EVENTS
from runtime.contract import CAMERA_ORDER
from scenes.camera_projection import CameraCalibration

PRODUCT_VARIANTS = ("original", "drivever-fp32", "drivever-int8")  # the rows of a scene's sub-score table


@dataclass(frozen=True)
class SceneInfo:
    """What the index lists about one test scene besides the planners' results."""

    index: int  # position in the evaluation arrays
    token: str
    log_name: str
    scenario: str
    command: int  # 0..3 = left, straight, right, unknown
    speed: float  # [m/s]
    cameras: dict  # camera name -> JPEG path (None: no image)
    calibrations: dict  # camera name -> CameraCalibration of the current frame (None: no image)
    human: np.ndarray  # (8, 3) the logged future in the ego frame


@dataclass
class RunData:
    """Everything the site shows, read once from a run folder."""

    root: Path
    split: str
    planners: list[str]
    evals: dict  # planner -> load_planner_eval(...) dict
    scenes: list[SceneInfo]  # in evaluation order (the first `max_scenes`)
    threshold: float  # the gate p_th the evaluation ran with
    alpha: float
    scale: dict  # the run's Scale.to_dict() (bootstrap resamples, seed, sweeps)
    int8: bool

    @property
    def data_root(self) -> Path:
        return self.root / "data"

    def variant_columns(self, planner: str) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.evals[planner]["names"])}


def _stage_hint(run: Path, stage: str) -> str:
    return (f"run the `{stage}` stage: `drivever benchmark --out {run} --scale SCALE` (it resumes and runs only "
            f"the stages that are missing or out of date)")


def _manifest(run: Path, stage: str) -> dict:
    path = run / "stages" / f"{stage}.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{run}: the `{stage}` stage has not finished ({path} is missing); "
                                f"{_stage_hint(run, stage)}") from None
    except ValueError as e:
        raise ValueError(f"{path} is not a stage manifest ({e}); {_stage_hint(run, stage)}") from None


def _need(path: Path, run: Path, stage: str, what: str) -> Path:
    if not path.exists():
        raise FileNotFoundError(f"{run}: {what} ({path}) is missing; {_stage_hint(run, stage)}")
    return path


def load_run(run_dir: str | os.PathLike, max_scenes: int | None = None) -> RunData:
    """Read a finished benchmark run (world, plan, evaluate and report stages) for the browser.

    Raises FileNotFoundError / ValueError naming the stage to run when an output is missing or predates what the
    browser needs (the event steps the evaluation stage records)."""
    from evaluation.evaluate import load_planner_eval
    from evaluation.run_layout import PLANNERS, TEST_SPLIT
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader
    from scenes.metric_cache import cache_path

    run = Path(run_dir)
    if not run.is_dir():
        raise FileNotFoundError(f"run folder {run} does not exist (write one with `drivever benchmark --out {run}`)")
    if max_scenes is not None and max_scenes < 1:
        raise ValueError(f"max_scenes must be >= 1, got {max_scenes}")
    _manifest(run, "world")
    _need(run / "data" / "navsim_logs" / TEST_SPLIT, run, "world", f"the {TEST_SPLIT} logs")
    _need(run / "data" / "metric_cache", run, "world", "the metric cache")
    _manifest(run, "plan")
    ev_manifest = _manifest(run, "evaluate")
    info = ev_manifest.get("info", {})
    planners = list(info.get("planners") or PLANNERS)
    evals = {}
    for p in planners:
        path = _need(run / "eval" / f"{p}.npz", run, "evaluate", f"the evaluation of planner {p}")
        ev = load_planner_eval(path)
        missing = [k for k in EVENTS if k not in ev["events"]]
        if missing:
            raise ValueError(f"{path} has no {', '.join(missing)} (written by an older `evaluate` stage); "
                             f"{_stage_hint(run, 'evaluate')}")
        evals[p] = ev
    tokens = evals[planners[0]]["tokens"]
    for p in planners[1:]:
        if evals[p]["tokens"] != tokens:
            raise ValueError(f"eval/{p}.npz and eval/{planners[0]}.npz list different scenes; "
                             f"{_stage_hint(run, 'evaluate')}")
    report = _need(run / "report" / "report.json", run, "report", "the report")
    scale = json.loads(report.read_text()).get("scale", {})

    loader = SceneLoader(run / "data", TEST_SPLIT, SceneFilter(frame_interval=1))
    summary = _need(run / "data" / f"world_summary_{TEST_SPLIT}.json", run, "world", "the world summary")
    scenarios = {str(lg["log_name"]): str(lg.get("scenario", "unknown"))
                 for lg in json.loads(summary.read_text()).get("logs", [])}
    blobs = run / "data" / "sensor_blobs" / TEST_SPLIT
    scenes = []
    for i, tok in enumerate(tokens[:max_scenes]):
        try:
            scene = loader.get_scene(tok)
        except ValueError:
            raise ValueError(f"scene {tok} of the evaluation is not in {run / 'data'}: the world changed after the "
                             f"evaluation; {_stage_hint(run, 'evaluate')}") from None
        frame = scene.current_frame
        cams, calibrations = {}, {}
        for c in CAMERA_ORDER:
            cam = frame.cameras[c]
            rel = cam.camera_path
            cams[c] = _need(blobs / rel, run, "world", f"camera {c} of scene {tok}") if rel is not None else None
            calibrations[c] = CameraCalibration.from_camera(cam) if rel is not None else None
        log_name = scene.metadata.log_name
        _need(cache_path(run / "data", log_name, tok), run, "world", f"the metric cache of scene {tok}")
        ego = frame.ego_status
        scenes.append(SceneInfo(i, tok, log_name, scenarios.get(log_name, "unknown"), int(ego.command),
                                float(np.hypot(*ego.ego_velocity)), cams, calibrations,
                                scene.get_future_trajectory().poses))
    threshold = float(info.get("threshold", math.nan))
    alpha = float(info.get("alpha", math.nan))
    return RunData(run, TEST_SPLIT, planners, evals, scenes, threshold, alpha, scale, bool(info.get("int8", False)))
