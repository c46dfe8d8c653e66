"""Import per-token scores written by the official NAVSIM scorer (`run_pdm_score*.py`) from its CSV.

Real-NAVSIM users can then label candidates with NAVSIM's own numbers instead of ours. The CSV has one row
per token plus an `average` row (dropped here); failed tokens have `valid` False and NaN scores and are kept
as NaN so that they are counted, not silently scored 0 (navsim-reference.md 2.11).
"""
from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path

# official column -> our sub-score name, per metric version
V1_COLUMNS = {
    "no_at_fault_collisions": "NC",
    "drivable_area_compliance": "DAC",
    "driving_direction_compliance": "DDC",
    "time_to_collision_within_bound": "TTC",
    "ego_progress": "EP",
    "comfort": "C",
    "score": "PDMS",
}
V2_COLUMNS = {
    "no_at_fault_collisions": "NC",
    "drivable_area_compliance": "DAC",
    "driving_direction_compliance": "DDC",
    "traffic_light_compliance": "TLC",
    "ego_progress": "EP",
    "time_to_collision_within_bound": "TTC",
    "lane_keeping": "LK",
    "history_comfort": "HC",
    "two_frame_extended_comfort": "EC",
    "score": "EPDMS",
}
_SUMMARY_TOKENS = {"average", "average_all_frames", "average_expert_worse", "first_stage", "second_stage"}


@dataclass(frozen=True)
class OfficialScores:
    metric: str  # "pdms-v1.1" or "epdms-v2"
    scores: dict  # token -> {sub-score name: float (NaN if failed)}
    num_failed: int


def _to_float(text: str, path: Path, line: int, column: str) -> float:
    if text is None or text.strip() == "" or text.strip().lower() == "nan":
        return math.nan
    if text.strip().lower() in ("true", "false"):
        return 1.0 if text.strip().lower() == "true" else 0.0
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{path} line {line}: column {column!r} has {text!r}, expected a number") from None


def read_official_csv(path: str | os.PathLike) -> OfficialScores:
    """Read an official NAVSIM score CSV (v1.1 or v2, detected from its columns)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"official score CSV not found: {path}")
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames or []
        if "token" not in header:
            raise ValueError(f"{path} has no 'token' column; columns are {header}")
        is_v2 = "traffic_light_compliance" in header or "lane_keeping" in header
        columns = V2_COLUMNS if is_v2 else V1_COLUMNS
        missing = [c for c in columns if c not in header and c != "two_frame_extended_comfort"]
        if missing:
            raise ValueError(f"{path} lacks official columns {missing}")
        scores: dict = {}
        failed = 0
        for line, row in enumerate(reader, start=2):
            token = row["token"]
            if token in _SUMMARY_TOKENS:
                continue
            if token in scores:
                raise ValueError(f"{path} line {line}: token {token!r} appears twice")
            valid = row.get("valid", "True").strip().lower() != "false"
            values = {ours: _to_float(row.get(col), path, line, col) for col, ours in columns.items()}
            if not valid:
                values = {k: math.nan for k in values}
            if math.isnan(values["EPDMS" if is_v2 else "PDMS"]):
                failed += 1
            scores[token] = values
    return OfficialScores("epdms-v2" if is_v2 else "pdms-v1.1", scores, failed)
