"""Test-time scaling beyond the paper, on the runtime `Verifier`: iterative refinement and best-of-N.

- **Iterative refinement**: refine, then verify the refined trajectory again, up to K steps; stop as soon as
  the gate closes (p <= threshold). Step 1 is the paper's single refinement.
- **Best-of-N**: a planner's N candidates (its trajectory plus N - 1 deterministic variants of it, see
  `candidate_variants`) go through the confidence head in one call; the most confident one (lowest p, "needs
  no correcting") is kept and then verified as usual.

Both reuse the scene tokens of one encoder run (`Verifier.encode`), so their extra cost is head calls only;
the functions return that cost in milliseconds.
"""
from __future__ import annotations

import time

import numpy as np

from runtime.contract import wrap_heading

# (speed scale, lateral offset at 4 s [m]) of best-of-N's candidates, in order; the first is the planner's own.
VARIANT_GRID = ((1.0, 0.0), (0.75, 0.0), (1.25, 0.0), (0.5, 0.0), (1.0, 1.0), (1.0, -1.0), (0.75, 1.0),
                (0.75, -1.0), (0.0, 0.0), (1.25, 1.0), (1.25, -1.0), (0.5, 0.5), (0.5, -0.5), (1.0, 2.0),
                (1.0, -2.0), (1.5, 0.0))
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


def candidate_variants(traj: np.ndarray, n: int) -> np.ndarray:
    """(n, 8, 3) float32: the trajectory itself, then VARIANT_GRID's re-timed / bent variants of it."""
    if not 1 <= n <= len(VARIANT_GRID):
        raise ValueError(f"n must lie in 1..{len(VARIANT_GRID)}, got {n}")
    return np.stack([bend(retime(traj, s), b) for s, b in VARIANT_GRID[:n]]).astype(np.float32)


def iterative_refine(verifier, scene_tokens: np.ndarray, ego_status, command, trajectory: np.ndarray,
                     max_steps: int) -> dict:
    """Refine up to `max_steps` times, stopping when the gate closes.

    Returns {"trajectories": (max_steps, 8, 3) the result after 1..max_steps steps (repeated once stopped),
    "steps": refinements actually applied, "confidence": (max_steps,) p before each step (NaN after the stop),
    "ms": head time of all calls, "ms_cumulative": (max_steps,) head time spent up to and including step k}.
    """
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    cur = np.asarray(trajectory, dtype=np.float32)
    outs = np.empty((max_steps, 8, 3), np.float32)
    conf = np.full(max_steps, np.nan, np.float32)
    steps, ms, stopped = 0, 0.0, False
    cumulative = np.zeros(max_steps)
    for k in range(max_steps):
        if not stopped:
            r = verifier.refine(None, ego_status, command, cur, scene_tokens=scene_tokens)
            ms += r.timings["confidence"] + r.timings["refinement"]
            conf[k] = r.confidence
            if bool(r.refined):
                cur = r.trajectory
                steps += 1
            else:
                stopped = True
        outs[k] = cur
        cumulative[k] = ms
    return {"trajectories": outs, "steps": steps, "confidence": conf, "ms": ms, "ms_cumulative": cumulative}


def best_of_n(verifier, scene_tokens: np.ndarray, ego_status, command, candidates: np.ndarray) -> dict:
    """Keep the most confident of N candidates (lowest p), then refine it as usual.

    Returns {"index", "confidence": (N,), "selected": (8, 3), "refined": (8, 3), "gated": bool, "ms"}.
    """
    t0 = time.perf_counter()
    p = np.asarray(verifier.confidence(scene_tokens, ego_status, command, candidates), dtype=np.float64)
    ms = (time.perf_counter() - t0) * 1e3
    p = np.where(np.isfinite(p), p, np.inf)  # a non-finite confidence is never chosen
    i = int(np.argmin(p))
    r = verifier.refine(None, ego_status, command, candidates[i], scene_tokens=scene_tokens)
    ms += r.timings["confidence"] + r.timings["refinement"]
    return {"index": i, "confidence": p.astype(np.float32), "selected": np.asarray(candidates[i], np.float32),
            "refined": r.trajectory, "gated": bool(r.refined), "ms": ms}
