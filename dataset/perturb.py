"""Perturbed copies of a trajectory: the same path driven faster or slower (`retime`) and bent sideways (`bend`).

Best-of-N's candidate variants (evaluation.scaling) and the dataset's near-human rows (`perturbed_humans`) are
made from these two moves.
"""
from __future__ import annotations

import numpy as np

from runtime.contract import wrap_heading

HORIZON_S = 4.0  # [s] last pose of a NAVSIM trajectory
_MIN_SEG = 0.05  # [m] shorter segments keep the input heading (standing still)


def retime(traj: np.ndarray, scale: float) -> np.ndarray:
    """The same path driven at `scale` times the speed: pose i moves to arc length scale * s_i (extrapolated
    straight along the last heading beyond the end)."""
    traj = np.asarray(traj, dtype=np.float64)
    pts = np.vstack([[0.0, 0.0, 0.0], traj])  # (9, 3) with the current pose
    seg = np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])  # (9,) arc length [m]
    target = scale * s[1:]
    out = np.empty_like(traj)
    for k in range(2):
        out[:, k] = np.interp(target, s, pts[:, k]) if s[-1] > 0 else 0.0
    heading = np.unwrap(pts[:, 2])
    out[:, 2] = np.interp(target, s, heading) if s[-1] > 0 else traj[:, 2]
    beyond = target > s[-1]
    if beyond.any():
        extra = target[beyond] - s[-1]
        h = pts[-1, 2]
        out[beyond, 0] = pts[-1, 0] + extra * np.cos(h)
        out[beyond, 1] = pts[-1, 1] + extra * np.sin(h)
        out[beyond, 2] = h
    out[:, 2] = wrap_heading(out[:, 2])
    return out


def bend(traj: np.ndarray, offset_m: float) -> np.ndarray:
    """Shift the path sideways by offset * (t / 4 s)^2 along each pose's left normal; headings follow the new path."""
    traj = np.asarray(traj, dtype=np.float64)
    if offset_m == 0.0:
        return traj.copy()
    t = 0.5 * np.arange(1, len(traj) + 1)
    d = offset_m * (t / HORIZON_S) ** 2
    out = traj.copy()
    out[:, 0] -= d * np.sin(traj[:, 2])
    out[:, 1] += d * np.cos(traj[:, 2])
    old = np.diff(np.vstack([[0.0, 0.0], traj[:, :2]]), axis=0)
    new = np.diff(np.vstack([[0.0, 0.0], out[:, :2]]), axis=0)
    moving = (np.linalg.norm(old, axis=1) > _MIN_SEG) & (np.linalg.norm(new, axis=1) > _MIN_SEG)
    turn = wrap_heading(np.arctan2(new[:, 1], new[:, 0]) - np.arctan2(old[:, 1], old[:, 0]))
    out[:, 2] = wrap_heading(traj[:, 2] + np.where(moving, turn, 0.0))
    return out


def perturbed_humans(human: np.ndarray, n: int, rng: np.random.Generator, max_speed_change: float = 0.5,
                     max_offset_m: float = 2.0) -> np.ndarray:
    """(n, 8, 3) float32: the human path re-timed by a factor drawn from 1 +- `max_speed_change` and bent by an
    offset at 4 s drawn from +- `max_offset_m` (uniform), so that the verifier also sees near-human mistakes
    (too fast, too slow, drifting) and the small corrections back to the human."""
    if n < 0 or not 0 <= max_speed_change <= 1 or max_offset_m < 0:
        raise ValueError(f"need n >= 0, 0 <= max_speed_change <= 1 and max_offset_m >= 0, got {n}, "
                         f"{max_speed_change}, {max_offset_m}")
    scales = rng.uniform(1.0 - max_speed_change, 1.0 + max_speed_change, n)
    offsets = rng.uniform(-max_offset_m, max_offset_m, n)
    out = [bend(retime(human, s), b) for s, b in zip(scales, offsets)]
    return np.asarray(out, dtype=np.float32).reshape(n, *np.shape(human))
