"""Generate one log without images and score the human and constant velocity in each of its scenes (PDMS v1.1):
how a scenario is checked (its tests, `perf/scenario_scan.py`)."""
from __future__ import annotations

import os
from dataclasses import replace

import numpy as np

from scenes.world.generate import WorldConfig, generate_log
from scoring.pdm_closed import add_pdm_closed_reference
from scoring.split_scoring import score_split


def episode_scores(out: str | os.PathLike, split: str, seed: int, index: int, scenario: str | None = None,
                   config: WorldConfig = WorldConfig()) -> tuple[dict, np.ndarray, np.ndarray]:
    """(log statistics, human PDMS per scene, constant-velocity PDMS per scene), scenes in time order.

    The log is written under `out` (64x36, no images). `scenario` forces the log's scenario (all sampling weight
    on it). Raises RuntimeError if a scene cannot be scored."""
    cfg = replace(config, render=False,
                  scenario_weights=((scenario, 1.0),) if scenario is not None else config.scenario_weights)
    stats = generate_log(out, split, seed, index, (64, 36), cfg, add_pdm_closed_reference)
    scores = []
    for agent in ("human", "constant-velocity"):
        rows = score_split(out, split, agent, "pdms", 1, False)
        errors = [r["error"] for r in rows if r["error"]]
        if errors:
            raise RuntimeError(f"{stats['log_name']}: {agent} could not be scored: {errors[0]}")
        scores.append(np.array([r["score"] for r in rows]))
    return stats, scores[0], scores[1]
