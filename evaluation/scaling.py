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

from dataset.perturb import bend, retime

# (speed scale, lateral offset at 4 s [m]) of best-of-N's candidates, in order; the first is the planner's own.
VARIANT_GRID = ((1.0, 0.0), (0.75, 0.0), (1.25, 0.0), (0.5, 0.0), (1.0, 1.0), (1.0, -1.0), (0.75, 1.0),
                (0.75, -1.0), (0.0, 0.0), (1.25, 1.0), (1.25, -1.0), (0.5, 0.5), (0.5, -0.5), (1.0, 2.0),
                (1.0, -2.0), (1.5, 0.0))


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
