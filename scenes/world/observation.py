"""The metric cache's object observation: GT boxes of the current and future frames (2 Hz) interpolated per
track to 10 Hz, as NAVSIM's metric caching does (navsim-reference.md 6).

- Boxes go to the global frame with each frame's own ego pose (navsim-reference.md 1.7).
- Per track token: x, y, unwrapped heading and (agents only) vx, vy are interpolated linearly in time.
- A track is present only between its first and last observed frame; a track seen in a single frame is
  present, unchanged, at every step.
- Type and dimensions come from the track's first appearance. Static objects get zero velocity.
Times are handled in integer microseconds, so a step that coincides with a frame reproduces it exactly.
"""
from __future__ import annotations

import numpy as np

from scenes.dataclasses import Frame, wrap_angle
from scenes.metric_cache import AGENT_TYPES, NUM_OBSERVATION_STEPS, OBJECT_TYPES, OBSERVATION_DT_S, Observation

STEP_US = int(round(OBSERVATION_DT_S * 1e6))


def global_boxes(frame: Frame) -> dict:
    """Boxes of one frame in the global frame: token -> (type, x, y, heading, length, width, height, vx, vy)."""
    ann = frame.annotations
    out = {}
    if ann is None:
        return out
    x0, y0, h0 = frame.ego_status.ego_pose
    c, s = np.cos(h0), np.sin(h0)
    for j, tok in enumerate(ann.track_tokens):
        kind = ann.names[j]
        if kind not in OBJECT_TYPES:
            continue  # e.g. "ego"
        bx, by, _, length, width, height, bh = ann.boxes[j]
        gx, gy = x0 + c * bx - s * by, y0 + s * bx + c * by
        if kind in AGENT_TYPES:
            lvx, lvy = ann.velocity_3d[j, :2]
            vx, vy = c * lvx - s * lvy, s * lvx + c * lvy
        else:
            vx = vy = 0.0
        out[tok] = (kind, gx, gy, float(wrap_angle(bh + h0)), length, width, height, vx, vy)
    return out


def build_observation(frames, num_steps: int = NUM_OBSERVATION_STEPS) -> Observation:
    """Observation from `frames` = [current frame, future frames...] (each with global ego pose)."""
    t0 = frames[0].timestamp
    times = [f.timestamp - t0 for f in frames]  # [us]
    per_frame = [global_boxes(f) for f in frames]
    order: list[str] = []
    first: dict[str, tuple] = {}
    samples: dict[str, list] = {}
    for t, boxes in zip(times, per_frame):
        for tok, b in boxes.items():
            if tok not in first:
                order.append(tok)
                first[tok] = b
                samples[tok] = []
            samples[tok].append((t, b[1], b[2], b[3], b[7], b[8]))
    m = len(order)
    step_t = np.arange(num_steps, dtype=np.int64) * STEP_US
    present = np.zeros((num_steps, m), dtype=bool)
    vals = {k: np.full((num_steps, m), np.nan) for k in ("x", "y", "heading", "vx", "vy")}
    for j, tok in enumerate(order):
        a = np.array(samples[tok], dtype=np.float64)  # (n, 6): t, x, y, heading, vx, vy
        if len(a) == 1:
            present[:, j] = True
            for k, col in (("x", 1), ("y", 2), ("heading", 3), ("vx", 4), ("vy", 5)):
                vals[k][:, j] = a[0, col]
            continue
        mask = (step_t >= a[0, 0]) & (step_t <= a[-1, 0])
        present[:, j] = mask
        t = step_t[mask].astype(np.float64)
        vals["x"][mask, j] = np.interp(t, a[:, 0], a[:, 1])
        vals["y"][mask, j] = np.interp(t, a[:, 0], a[:, 2])
        vals["heading"][mask, j] = wrap_angle(np.interp(t, a[:, 0], np.unwrap(a[:, 3])))
        vals["vx"][mask, j] = np.interp(t, a[:, 0], a[:, 4])
        vals["vy"][mask, j] = np.interp(t, a[:, 0], a[:, 5])
    return Observation(
        tokens=tuple(order),
        types=tuple(first[t][0] for t in order),
        length=np.array([first[t][4] for t in order], dtype=np.float64),
        width=np.array([first[t][5] for t in order], dtype=np.float64),
        height=np.array([first[t][6] for t in order], dtype=np.float64),
        present=present,
        **vals,
    )
