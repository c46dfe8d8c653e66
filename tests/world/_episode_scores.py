"""Generate one log without images and score the human and constant velocity in each of its scenes (PDMS v1.1)."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from scenes.world.generate import WorldConfig, generate_log
from scoring.pdm_closed import add_pdm_closed_reference
from scoring.split_scoring import score_split


def episode_scores(out: Path, split: str, seed: int, index: int, scenario: str | None = None,
                   config: WorldConfig = WorldConfig()) -> tuple[dict, np.ndarray, np.ndarray]:
    """(log statistics, human PDMS per scene, constant-velocity PDMS per scene), scenes in time order.

    `scenario` forces the log's scenario (all sampling weight on it)."""
    cfg = replace(config, render=False,
                  scenario_weights=((scenario, 1.0),) if scenario is not None else config.scenario_weights)
    stats = generate_log(out, split, seed, index, (64, 36), cfg, add_pdm_closed_reference)
    scores = []
    for agent in ("human", "constant-velocity"):
        rows = score_split(out, split, agent, "pdms", 1, False)
        assert not any(r["error"] for r in rows), [r["error"] for r in rows if r["error"]]
        scores.append(np.array([r["score"] for r in rows]))
    return stats, scores[0], scores[1]
