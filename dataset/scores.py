"""Where candidate scores come from: our vectorised PDM scorer, or a per-(token, candidate) CSV.

A CSV written by `drivever score` has one row per (token, candidate) with the candidate's index in the
trajectory file it scored. To score the dataset's candidates with another scorer, write them with
`export_candidates` (tokens, trajectories (S, N_c + 1, 8, 3), names; the last row of each scene is the
human), score that file, and pass the CSV and the file back (`scores_csv`, `candidates`).

The official NAVSIM CSV scores one trajectory per token, so it can only give the human threshold (the mean
PDMS of the human agent over the split), never the candidates' labels.
"""
from __future__ import annotations

import csv
import math
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from scenes.atomic import read_npz
from runtime.contract import N_POSES, POSE_DIM
from runtime.manifest import sha256_file

HUMAN_NAME = "human"


def score_with_scorer(cache, trajectories: np.ndarray, metric: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(score (N,), sub-scores {name: (N,)}) of (N, 8, 3) local trajectories in one vectorised call."""
    from scoring.pdm_score import score_candidates

    r = score_candidates(cache, trajectories, metric)
    return np.asarray(r.score, dtype=np.float64), {k: np.asarray(v, dtype=np.float64) for k, v in r.subscores.items()}


def read_candidate_file(path: str | os.PathLike) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """token -> (trajectories (N_c + 1, 8, 3), names (N_c + 1,)) of a file written by `export_candidates`."""
    a, meta = read_npz(path)
    missing = [k for k in ("tokens", "trajectories", "names") if k not in a]
    if missing:
        raise ValueError(f"{path} lacks arrays {missing}; expected a file written by `drivever dataset --export-candidates`")
    t, tr, nm = a["tokens"], a["trajectories"], a["names"]
    if tr.ndim != 4 or tr.shape[2:] != (N_POSES, POSE_DIM) or tr.shape[:2] != nm.shape or len(t) != len(tr):
        raise ValueError(f"{path}: trajectories {tr.shape}, names {nm.shape}, tokens {t.shape} disagree")
    return {str(tok): (tr[i], nm[i]) for i, tok in enumerate(t)}


def read_candidate_csv(path: str | os.PathLike) -> dict[str, dict[str, dict[str, float]]]:
    """token -> candidate name -> {score, sub-scores...} from a per-(token, candidate) CSV (`drivever score`).

    Rows with an error, or without a finite score, are dropped (those candidates count as unscored).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"score CSV not found: {path}")
    out: dict = defaultdict(dict)
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        header = reader.fieldnames or []
        missing = [c for c in ("token", "candidate", "score") if c not in header]
        if missing:
            raise ValueError(f"{path} lacks columns {missing}; expected one row per (token, candidate) as "
                             f"`drivever score` writes")
        skip = {"metric", "token", "candidate", "log_name", "error", "overridden", "score_without_ec"}
        subs = [c for c in header if c not in skip and c.isupper()]
        for line, row in enumerate(reader, start=2):
            if row.get("error"):
                continue
            try:
                score = float(row["score"])
            except (TypeError, ValueError):
                raise ValueError(f"{path} line {line}: score {row['score']!r} is not a number") from None
            if not math.isfinite(score):
                continue
            vals = {"score": score}
            for c in subs:
                try:
                    vals[c] = float(row[c]) if row[c] not in (None, "") else math.nan
                except ValueError:
                    raise ValueError(f"{path} line {line}: column {c!r} has {row[c]!r}, expected a number") from None
            out[row["token"]][row["candidate"]] = vals
    return dict(out)


def human_threshold_from_official(path: str | os.PathLike, tokens) -> dict:
    """Mean human PDMS over `tokens` from an official NAVSIM CSV of the human agent."""
    from scoring.official_csv import read_official_csv

    off = read_official_csv(path)
    key = "EPDMS" if off.metric == "epdms-v2" else "PDMS"
    vals = [off.scores[t][key] for t in tokens if t in off.scores]
    finite = [v for v in vals if math.isfinite(v)]
    if not finite:
        raise ValueError(f"official CSV {path} scores none of the split's {len(list(tokens))} scenes")
    if max(finite) > 1.0 + 1e-9:
        raise ValueError(f"official CSV {path} has {key} values above 1 ({max(finite)}); expected the 0..1 scale")
    return {"value": float(np.mean(finite)), "source": f"official-csv sha256:{sha256_file(path)[:16]}",
            "metric": off.metric, "scenes": len(finite), "missing": len(list(tokens)) - len(vals),
            "failed": len(vals) - len(finite)}
