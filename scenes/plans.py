"""The plans file: one trajectory set per scene, as planners write it and the scorer, verifier and evaluation read it.

A plans file is a pickle-free `.npz` with `tokens` (S,) scene tokens and `trajectories` (S, N, 8, 3) float32: N
candidate trajectories per scene, each 8 poses (x, y, heading) at 0.5 s .. 4.0 s in the scene's ego frame. An
optional `names` names the candidates: (N,) the same for every scene (one official score CSV per name in
`drivever parity --cache`), or (S, N) per scene (the dataset's candidate export: each candidate's source). An
optional `scores` (S, N) float32 holds the planner's own score of each candidate (e.g. a multi-mode planner's
classification scores); files without it read as before.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime.contract import N_POSES, POSE_DIM
from scenes.atomic import read_npz, str_array, write_npz

TRAJECTORY_SHAPE = ("S", "N", N_POSES, POSE_DIM)


@dataclass(frozen=True)
class Plans:
    """A read plans file: tokens (S,) str, trajectories (S, N, 8, 3) float32, names (N,) or (S, N) str, or None,
    scores (S, N) float32 (the planner's own score of each candidate), or None."""

    tokens: np.ndarray
    trajectories: np.ndarray
    names: np.ndarray | None = None
    scores: np.ndarray | None = None

    def by_token(self) -> dict[str, np.ndarray]:
        """token -> (N, 8, 3) float64 (the scorer's precision)."""
        return {str(t): self.trajectories[i].astype(np.float64) for i, t in enumerate(self.tokens)}


def _check(where: str, tokens: np.ndarray, traj: np.ndarray, names, scores=None) -> None:
    if tokens.ndim != 1 or traj.ndim != 4 or traj.shape[2:] != (N_POSES, POSE_DIM) or len(traj) != len(tokens):
        raise ValueError(f"{where}: trajectories {traj.shape} for tokens {tokens.shape}, expected "
                         f"(S, N, {N_POSES}, {POSE_DIM}) and (S,)")
    if traj.dtype.kind != "f" or not np.all(np.isfinite(traj)):
        raise ValueError(f"{where}: trajectories must be finite floats (dtype {traj.dtype})")
    if names is not None and np.shape(names) not in (traj.shape[1:2], traj.shape[:2]):
        raise ValueError(f"{where}: names of shape {np.shape(names)} for {traj.shape[0]} scenes x {traj.shape[1]} "
                         f"candidates, expected (N,) or (S, N)")
    if scores is not None and (np.shape(scores) != traj.shape[:2] or scores.dtype.kind != "f"
                               or not np.all(np.isfinite(scores))):
        raise ValueError(f"{where}: scores must be finite floats of shape (S, N) = {traj.shape[:2]}, got "
                         f"{np.shape(scores)} ({np.asarray(scores).dtype})")


def write_plans(path: str | os.PathLike, tokens, trajectories, names=None, scores=None) -> Path:
    """Check and write a plans file atomically (float32, reproducible bytes; without scores, the same bytes as
    before scores existed)."""
    traj = np.asarray(trajectories, dtype=np.float32)
    tok = str_array(tokens)
    sc = None if scores is None else np.asarray(scores, dtype=np.float32)
    _check(f"plans for {path}", tok, traj, names, sc)
    arrays = {"tokens": tok, "trajectories": traj}
    if names is not None:
        arrays["names"] = str_array(np.ravel(names)).reshape(np.shape(names))
    if sc is not None:
        arrays["scores"] = sc
    return write_npz(path, arrays)


def read_plans(path: str | os.PathLike) -> Plans:
    """Read and check a plans file; a missing, unreadable or malformed file raises naming it and what was expected."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"plans file not found: {path}")
    z, _ = read_npz(path)
    missing = [k for k in ("tokens", "trajectories") if k not in z]
    if missing:
        raise ValueError(f"{path} lacks arrays {missing}; expected `tokens` (S,) and `trajectories` "
                         f"(S, N, {N_POSES}, {POSE_DIM})")
    tokens, traj = z["tokens"], z["trajectories"]
    names = z["names"].astype(str) if "names" in z else None
    scores = z.get("scores")
    _check(str(path), tokens, traj, names, scores)
    return Plans(tokens.astype(str), traj.astype(np.float32), names,
                 None if scores is None else scores.astype(np.float32))
