"""Scene-filter rules: keep the scenes that make a benchmark hard in NAVSIM's way.

NAVSIM's navtrain/navtest are filtered for challenging scenes: situations "where the ego history cannot be
extrapolated into a plan". The `challenging` rule keeps a scene when constant velocity does not already solve it
(its PDMS < cv_max) and the human trajectory, the reference the labels are built from, is good (PDMS >= human_min;
the paper builds its dataset from high-quality scenes). The file format is `scenes.scene_filters`.
"""
from __future__ import annotations

import math
import os
from collections import Counter
from dataclasses import asdict, dataclass

from scenes.scene_filters import FILTER_FORMAT, RULE_NAMES

KEPT = "kept"
CV_SOLVES = "constant velocity solves it"
HUMAN_FAILS = "human trajectory fails"
UNSCORABLE = "unscorable"


@dataclass(frozen=True)
class ChallengingRule:
    """Drop scenes that constant velocity solves (PDMS >= cv_max) or whose human fails (PDMS < human_min)."""

    cv_max: float = 0.8
    human_min: float = 0.8
    name: str = "challenging"

    def __post_init__(self) -> None:
        for field_name in ("cv_max", "human_min"):
            v = getattr(self, field_name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"{field_name} must be a PDMS in [0, 1], got {v!r}")
        if self.name not in RULE_NAMES:
            raise ValueError(f"rule name {self.name!r} is not one of {RULE_NAMES}")

    def decide(self, cv_pdms: float, human_pdms: float) -> str:
        """KEPT or the reason the scene is dropped."""
        if math.isnan(cv_pdms) or math.isnan(human_pdms):
            return UNSCORABLE
        if cv_pdms >= self.cv_max:
            return CV_SOLVES
        if human_pdms < self.human_min:
            return HUMAN_FAILS
        return KEPT


RULES = {"challenging": ChallengingRule}


def make_rule(name: str, **params) -> ChallengingRule:
    if name not in RULES:
        raise ValueError(f"unknown scene-filter rule {name!r}, expected one of {tuple(RULES)}")
    return RULES[name](**params)


def _per_token_scores(rows: list[dict]) -> dict[str, tuple[float, str]]:
    """token -> (PDMS, error) from `score_split` rows of a one-candidate agent."""
    out = {}
    for r in rows:
        out[r["token"]] = (float(r["score"]) if not r.get("error") else math.nan, r.get("error", ""))
    return out


def compute_scene_filter(data_root: str | os.PathLike, split: str, rule: ChallengingRule, workers: int = 1,
                         progress: bool = True, parallel=None) -> dict:
    """Score constant velocity and the human (PDMS v1.1) in every scene of the split and apply the rule.

    parallel: a `parallel.Parallel` backend (default: `workers` local processes)."""
    from scenes.dataclasses import SceneFilter
    from scenes.loader import SceneLoader
    from scoring.split_scoring import score_split

    loader = SceneLoader(data_root, split, SceneFilter(frame_interval=1))
    cv = _per_token_scores(score_split(data_root, split, "constant-velocity", "pdms", workers, progress,
                                                parallel=parallel))
    human = _per_token_scores(score_split(data_root, split, "human", "pdms", workers, progress, parallel=parallel))
    scenes, kept = {}, []
    for token in loader.tokens:
        c, c_err = cv.get(token, (math.nan, "not scored"))
        h, h_err = human.get(token, (math.nan, "not scored"))
        decision = rule.decide(c, h)
        entry = {"log": loader.log_name(token), "scenario": loader.scene_name(token) or "unknown",
                 "cv_pdms": c, "human_pdms": h, "kept": decision == KEPT, "reason": decision}
        if decision == UNSCORABLE:
            entry["error"] = c_err or h_err
        scenes[token] = entry
        if decision == KEPT:
            kept.append(token)
    return {"format": FILTER_FORMAT, "split": split, "rule": asdict(rule), "metric": "pdms-v1.1",
            "scorer_agents": ["constant-velocity", "human"], "tokens": kept, "scenes": scenes,
            "counts": keep_counts(scenes)}


def keep_counts(scenes: dict[str, dict]) -> dict:
    """Scenes / kept / drop reasons overall and per scenario."""
    per: dict[str, Counter] = {}
    for s in scenes.values():
        c = per.setdefault(s["scenario"], Counter())
        c["scenes"] += 1
        c["kept" if s["kept"] else s["reason"]] += 1
    total = Counter()
    for c in per.values():
        total.update(c)
    return {"total": dict(total), "per_scenario": {k: dict(v) for k, v in sorted(per.items())}}


def format_keep_table(document: dict) -> str:
    """Markdown table of the keep rate per scenario (and of its share of the kept scenes)."""
    counts = document["counts"]
    kept_total = max(1, counts["total"].get("kept", 0))
    lines = [f"scene filter {document['rule']['name']} on {document['split']} "
             f"({', '.join(f'{k}={v}' for k, v in document['rule'].items() if k != 'name')})",
             "| scenario | scenes | kept | keep rate | share of kept | CV solves | human fails | unscorable |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    rows = list(counts["per_scenario"].items()) + [("**all**", counts["total"])]
    for name, c in rows:
        n, k = c.get("scenes", 0), c.get("kept", 0)
        lines.append(f"| {name} | {n} | {k} | {100.0 * k / max(1, n):.1f}% | {100.0 * k / kept_total:.1f}% | "
                     f"{c.get(CV_SOLVES, 0)} | {c.get(HUMAN_FAILS, 0)} | {c.get(UNSCORABLE, 0)} |")
    return "\n".join(lines)
