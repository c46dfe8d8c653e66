"""Trajectory preparation for the PDM score: agent poses -> global poses -> 41 interpolated ego states.

Follows navsim-reference.md §2.1 (steps 2-4) and the `timing` conventions of the golden README
(`/work/shared/golden/pdms-v1.1/README.md`): integer-µs time stamps built by truncation, linear
interpolation in µs, heading unwrapped / interpolated / wrapped, sample times clipped to the knots' span.
All functions are vectorised over leading (proposal) axes and work in float64.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from runtime.contract import wrap_heading
from scenes.vehicle import STATE_DIM, StateIndex

NUM_SAMPLES = 41  # states t0 + 0.0 ... 4.0 s (navsim-reference.md §2.1 step 4)
SAMPLE_INTERVAL_S = 0.1  # [s]
CANDIDATE_POSES = 8  # NAVSIM `Trajectory` default: 8 poses ...
CANDIDATE_INTERVAL_S = 0.5  # ... at 0.5 s [s]
REFERENCE_POSES = 51  # PDM-Closed trajectory: t0 + 0.0 ... 5.0 s (navsim-reference.md §4)
REFERENCE_INTERVAL_US = 100_000  # reference knots are exactly t0 + 100000·k µs (golden README `timing`)

# Columns interpolated linearly / as an angle; the rest (steering rate, yaw rate, yaw acceleration) are 0 in the
# interpolated states (golden README, `input_states`).
_LINEAR_COLUMNS = np.array(
    [
        StateIndex.X,
        StateIndex.Y,
        StateIndex.VELOCITY_X,
        StateIndex.VELOCITY_Y,
        StateIndex.ACCELERATION_X,
        StateIndex.ACCELERATION_Y,
        StateIndex.STEERING_ANGLE,
    ]
)


def _as_float_array(name: str, value: object, shape: Sequence[int | None], shape_text: str) -> np.ndarray:
    """Convert to float64 and check the trailing shape (None = any size) and finiteness."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a numeric array of shape {shape_text}") from error
    if array.ndim < len(shape) or any(
        expected is not None and actual != expected
        for actual, expected in zip(array.shape[array.ndim - len(shape):], shape)
    ):
        raise ValueError(f"{name} must have shape {shape_text}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must contain only finite values")
    return array


def _check_ndim(name: str, array: np.ndarray, ndim: int, shape_text: str) -> None:
    if array.ndim != ndim:
        raise ValueError(f"{name} must have shape {shape_text}, got {array.shape}")


def _as_time_array(name: str, value: object) -> np.ndarray:
    """Integer µs time stamps as a 1-D int64 array."""
    array = np.asarray(value)
    if array.ndim != 1 or array.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array of integer µs time stamps, got shape {array.shape}")
    if not np.issubdtype(array.dtype, np.integer):
        raise ValueError(f"{name} must hold integer µs time stamps, got dtype {array.dtype}")
    return array.astype(np.int64)


def _as_int(name: str, value: object) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer (µs), got {type(value).__name__}")
    return int(value)


def local_to_global(poses_local: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Compose ego-frame poses (..., T, 3) with the rear-axle origin pose (3,) (SE(2)); heading wrapped to [-pi, pi)."""
    poses = _as_float_array("poses_local", poses_local, (None, 3), "(..., T, 3)")
    origin_pose = _as_float_array("origin", origin, (3,), "(3,)")
    _check_ndim("origin", origin_pose, 1, "(3,)")
    x0, y0, heading0 = origin_pose
    cos0, sin0 = np.cos(heading0), np.sin(heading0)
    result = np.empty_like(poses)
    result[..., 0] = x0 + (cos0 * poses[..., 0] - sin0 * poses[..., 1])
    result[..., 1] = y0 + (sin0 * poses[..., 0] + cos0 * poses[..., 1])
    result[..., 2] = wrap_heading(heading0 + poses[..., 2])
    return result


def sample_times_us(t0_us: int, num_steps: int = NUM_SAMPLES, dt_s: float = SAMPLE_INTERVAL_S) -> np.ndarray:
    """Sample time stamps as the official code builds them: `int((dt·k + t0_us·1e-6)·1e6)`, k = 0..num_steps-1.

    The float round trip makes some stamps 1 µs below t0 + 100000·k (golden README `timing`); `np.arange` in
    the official code yields exactly dt·k, and `int()` truncates towards zero like `astype(int64)`.
    """
    t0 = _as_int("t0_us", t0_us)
    if _as_int("num_steps", num_steps) < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    times_s = np.arange(num_steps, dtype=np.float64) * float(dt_s) + t0 * 1e-6
    return (times_s * 1e6).astype(np.int64)


def candidate_knot_times_us(
    t0_us: int, num_poses: int = CANDIDATE_POSES, interval_s: float = CANDIDATE_INTERVAL_S
) -> np.ndarray:
    """Knot stamps of an agent trajectory: t0, then `int((t0_us·1e-6 + interval·j)·1e6)`, j = 1..num_poses."""
    t0 = _as_int("t0_us", t0_us)
    if _as_int("num_poses", num_poses) < 1:
        raise ValueError(f"num_poses must be >= 1, got {num_poses}")
    offsets_s = float(interval_s) * np.arange(1, num_poses + 1, dtype=np.float64)
    later = ((t0 * 1e-6 + offsets_s) * 1e6).astype(np.int64)
    return np.concatenate([np.array([t0], dtype=np.int64), later])


def interpolate_states(knot_times_us: np.ndarray, knot_states: np.ndarray, sample_times: np.ndarray) -> np.ndarray:
    """Sample (N, K, 11) knot states at integer-µs times (S,) -> (N, S, 11).

    Linear in µs for columns 0, 1, 3-7; heading unwrapped over the knots, interpolated and wrapped; columns 8-10
    are 0 (golden README `input_states`). Sample times are clipped to [first knot, last knot]. The arithmetic is
    that of scipy's `interp1d` (slope · (t - t_lo) + y_lo with the left-searchsorted bracket) used by nuPlan's
    `InterpolatedTrajectory`.
    """
    knots = _as_time_array("knot_times_us", knot_times_us)
    if knots.size < 2 or np.any(np.diff(knots) <= 0):
        raise ValueError("knot_times_us must hold >= 2 strictly increasing time stamps")
    states = _as_float_array("knot_states", knot_states, (knots.size, STATE_DIM), f"(N, {knots.size}, {STATE_DIM})")
    _check_ndim("knot_states", states, 3, f"(N, {knots.size}, {STATE_DIM})")
    samples = np.clip(_as_time_array("sample_times_us", sample_times), knots[0], knots[-1])

    hi = np.clip(np.searchsorted(knots, samples, side="left"), 1, knots.size - 1)
    lo = hi - 1
    knots_f = knots.astype(np.float64)
    span = (knots_f[hi] - knots_f[lo])[:, None]  # (S, 1)
    offset = (samples.astype(np.float64) - knots_f[lo])[:, None]

    result = np.zeros(states.shape[:1] + (samples.size, STATE_DIM), dtype=np.float64)
    linear = states[:, :, _LINEAR_COLUMNS]  # (N, K, 7)
    slope = (linear[:, hi] - linear[:, lo]) / span
    result[:, :, _LINEAR_COLUMNS] = slope * offset + linear[:, lo]

    heading = np.unwrap(states[:, :, StateIndex.HEADING], axis=-1)  # (N, K)
    heading_slope = (heading[:, hi] - heading[:, lo]) / span[:, 0]
    result[:, :, StateIndex.HEADING] = wrap_heading(heading_slope * offset[:, 0] + heading[:, lo])
    return result


def _check_ego_state(ego_state: np.ndarray) -> np.ndarray:
    state = _as_float_array("ego_state", ego_state, (STATE_DIM,), f"({STATE_DIM},)")
    _check_ndim("ego_state", state, 1, f"({STATE_DIM},)")
    return state


def candidate_input_states(ego_state: np.ndarray, t0_us: int, poses_local: np.ndarray) -> np.ndarray:
    """Interpolated simulator input (N, 41, 11) for agent trajectories (N, 8, 3) in the ego frame.

    navsim-reference.md §2.1 steps 2-4: compose with the initial rear-axle pose, stamp pose j at
    t0 + 0.5·(j+1) s with zero velocity/acceleration, prepend the initial ego state (knot 0) and sample 41 states.
    """
    state0 = _check_ego_state(ego_state)
    poses = _as_float_array("poses_local", poses_local, (None, 3), "(N, 8, 3)")
    _check_ndim("poses_local", poses, 3, "(N, 8, 3)")
    if poses.shape[1] < 1:
        raise ValueError(f"poses_local must have shape (N, 8, 3) with at least one pose, got {poses.shape}")
    t0 = _as_int("t0_us", t0_us)
    num_proposals, num_poses = poses.shape[:2]

    knot_states = np.zeros((num_proposals, num_poses + 1, STATE_DIM), dtype=np.float64)
    knot_states[:, 0] = state0
    knot_states[:, 1:, : StateIndex.HEADING + 1] = local_to_global(poses, state0[: StateIndex.HEADING + 1])
    knots = candidate_knot_times_us(t0, num_poses=num_poses)
    return interpolate_states(knots, knot_states, sample_times_us(t0))


def reference_input_states(t0_us: int, reference_knots: np.ndarray) -> np.ndarray:
    """Interpolated simulator input (41, 11) for the cached PDM-Closed reference, its knots taken as stored.

    ``reference_knots`` (K, 3) global rear-axle poses, or (K, 11) full states, at t0 + 100000·k µs exactly
    (golden README `timing`). Knot 0 is used as it is: in a real NAVSIM cache it is the ego rear axle projected
    onto PDM-Closed's path, not the ego pose, and the official scorer samples the cached trajectory without
    substituting the ego state (navsim-cache-v1.1 README, caveats; golden set pdms-v1.1-knot0). Poses given
    without states get zero velocity / acceleration, as every knot of a real cache has; the simulator reads only
    the poses (navsim-reference.md §7), so the other columns only shape the informational input columns.
    """
    t0 = _as_int("t0_us", t0_us)
    knots_in = _as_float_array("reference_knots", reference_knots, (None,), "(K, 3) or (K, 11)")
    if knots_in.ndim != 2 or knots_in.shape[1] not in (3, STATE_DIM) or knots_in.shape[0] < 2:
        raise ValueError(f"reference_knots must have shape (K, 3) or (K, {STATE_DIM}) with K >= 2, "
                         f"got {knots_in.shape}")
    num_knots = knots_in.shape[0]
    knot_states = np.zeros((1, num_knots, STATE_DIM), dtype=np.float64)
    knot_states[0, :, : knots_in.shape[1]] = knots_in
    knots = t0 + REFERENCE_INTERVAL_US * np.arange(num_knots, dtype=np.int64)
    return interpolate_states(knots, knot_states, sample_times_us(t0))[0]
