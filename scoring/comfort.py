"""Comfort metrics: v1.1 comfort C, v2 history comfort HC and two-frame extended comfort EC.

navsim-reference.md 2.8 (v1.1 extraction and bounds), 3.1 (v2 extraction), 3.2 (HC, EC); the HC past is
built as the v2 golden README describes. Inputs are (P, T, 11) state arrays at a uniform 0.1 s step.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.signal import savgol_filter

from runtime.contract import wrap_heading
from scenes.metric_cache import PastTrajectory
from scenes.vehicle import PACIFICA, StateIndex
from scoring.config import ComfortBounds, ComfortFilter, ExtendedComfortConfig

COMFORT_CHECKS = ("lon_accel", "lat_accel", "jerk", "lon_jerk", "yaw_accel", "yaw_rate")


def time_points(n: int, dt_s: float) -> np.ndarray:
    """Uniform time stamps [s] of n states, as the scorer builds them."""
    return np.arange(n, dtype=np.float64) * dt_s


def phase_unwrap(headings: np.ndarray) -> np.ndarray:
    """Unwrap angles along the last axis: subtract 2 pi times the running count of rounded 2 pi jumps."""
    two_pi = 2.0 * np.pi
    adjust = np.zeros_like(headings)
    adjust[..., 1:] = np.cumsum(np.round(np.diff(headings, axis=-1) / two_pi), axis=-1)
    return headings - two_pi * adjust


@lru_cache(maxsize=64)
def _savgol_operator(n: int, window: int, poly: int, deriv: int, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """Banded form of the (n, n) matrix A with savgol_filter(y) == A @ y (scipy mode 'interp').

    The filter is linear, so applying scipy to the identity gives A once. Row i only reads a window of
    columns; we keep (column index (n, W), coefficient (n, W)) of those windows. Filtering is then a gather,
    a product and a sum over W, and each row's result is independent of the batch it is computed in.
    """
    a = savgol_filter(np.eye(n), window_length=window, polyorder=poly, deriv=deriv, delta=delta, axis=-1).T
    nz = a != 0.0
    first = np.where(nz.any(axis=1), nz.argmax(axis=1), 0)
    last = np.where(nz.any(axis=1), n - 1 - nz[:, ::-1].argmax(axis=1), 0)
    width = int(np.max(last - first + 1))
    start = np.minimum(first, n - width)
    idx = start[:, None] + np.arange(width)[None, :]
    return idx, np.ascontiguousarray(np.take_along_axis(a, idx, axis=1))


def savgol(y: np.ndarray, window: int, poly: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """Savitzky-Golay filter (scipy ``savgol_filter``, mode 'interp') of every row along the last axis."""
    idx, coef = _savgol_operator(y.shape[-1], window, poly, deriv, float(delta))
    return np.sum(y[..., idx] * coef, axis=-1)


def approximate_derivative(y: np.ndarray, t: np.ndarray, window: int, poly: int, deriv: int) -> np.ndarray:
    """Savitzky-Golay derivative along the last axis with the mean step of ``t`` (scipy mode 'interp')."""
    window = min(window, len(t))
    if not poly < window:
        raise ValueError(f"savgol polyorder {poly} must be below the window {window}")
    dx = np.diff(t)
    if not (dx > 0).all():
        raise ValueError("time points must be strictly increasing")
    return savgol(y, window, poly, deriv, float(dx.mean()))


def _center_accelerations(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """v2: rear-axle accelerations moved to the box centre with nuPlan's shift (ref 3.1).

    nuPlan's ``get_acceleration_shifted`` adds d * w^2 + d * dw/dt to the longitudinal component and leaves the
    lateral one unchanged (displacement (d, 0)); we reproduce that formula as it is, not the rigid-body one.
    """
    d = PACIFICA.rear_axle_to_center
    w = states[..., StateIndex.ANGULAR_VELOCITY]
    dw = states[..., StateIndex.ANGULAR_ACCELERATION]
    ax = states[..., StateIndex.ACCELERATION_X] + d * w**2 + d * dw
    ay = states[..., StateIndex.ACCELERATION_Y] + 0.0
    return ax, ay


def _smooth(signal: np.ndarray, window: int, poly: int, decimals: int) -> np.ndarray:
    window = min(window, signal.shape[-1])
    return np.round(savgol(signal, window, poly), decimals=decimals)


def comfort_signals(states: np.ndarray, dt_s: float, flt: ComfortFilter) -> dict[str, np.ndarray]:
    """The six filtered comfort series (P, T) of one extraction variant (v1.1 or v2)."""
    n = states.shape[-2]
    t = time_points(n, dt_s)
    if flt.center_shift:
        ax, ay = _center_accelerations(states)
    else:
        ax, ay = states[..., StateIndex.ACCELERATION_X], states[..., StateIndex.ACCELERATION_Y]
    mag = np.hypot(states[..., StateIndex.ACCELERATION_X], states[..., StateIndex.ACCELERATION_Y])  # rear axle
    acc_w = n if flt.accel_window is None else flt.accel_window
    jerk_w = n if flt.jerk_window is None else flt.jerk_window
    heading = phase_unwrap(states[..., StateIndex.HEADING])

    def jerk(signal: np.ndarray) -> np.ndarray:
        smooth = _smooth(signal, flt.jerk_smooth_window, flt.accel_poly, flt.decimals)
        return np.round(approximate_derivative(smooth, t, jerk_w, flt.jerk_poly, 1), flt.decimals)

    return {
        "lon_accel": _smooth(ax, acc_w, flt.accel_poly, flt.decimals),
        "lat_accel": _smooth(ay, acc_w, flt.accel_poly, flt.decimals),
        "jerk": jerk(mag),
        "lon_jerk": jerk(ax),
        "yaw_accel": np.round(approximate_derivative(heading, t, flt.yaw_window, flt.yaw_accel_poly, 2), flt.decimals),
        "yaw_rate": np.round(approximate_derivative(heading, t, flt.yaw_window, flt.yaw_rate_poly, 1), flt.decimals),
    }


def comfort_bounds(b: ComfortBounds) -> dict[str, tuple[float, float]]:
    """Open interval of each check."""
    return {
        "lon_accel": (b.min_lon_accel, b.max_lon_accel),
        "lat_accel": (-b.max_abs_lat_accel, b.max_abs_lat_accel),
        "jerk": (-b.max_abs_mag_jerk, b.max_abs_mag_jerk),
        "lon_jerk": (-b.max_abs_lon_jerk, b.max_abs_lon_jerk),
        "yaw_accel": (-b.max_abs_yaw_accel, b.max_abs_yaw_accel),
        "yaw_rate": (-b.max_abs_yaw_rate, b.max_abs_yaw_rate),
    }


@dataclass(frozen=True)
class ComfortResult:
    """Per proposal: the score (1 iff all six checks pass) and per check ok / min / max."""

    score: np.ndarray  # (P,)
    ok: dict[str, np.ndarray]  # check -> (P,) bool
    minimum: dict[str, np.ndarray]
    maximum: dict[str, np.ndarray]


def comfort(states: np.ndarray, dt_s: float, flt: ComfortFilter, bounds: ComfortBounds) -> ComfortResult:
    """Six nuPlan comfort checks with strict bounds over the whole series (ref 2.8)."""
    sig = comfort_signals(states, dt_s, flt)
    lim = comfort_bounds(bounds)
    ok = {c: np.all((sig[c] > lim[c][0]) & (sig[c] < lim[c][1]), axis=-1) for c in COMFORT_CHECKS}
    score = np.all(np.stack([ok[c] for c in COMFORT_CHECKS]), axis=0).astype(np.float64)
    return ComfortResult(score, ok, {c: sig[c].min(axis=-1) for c in COMFORT_CHECKS},
                         {c: sig[c].max(axis=-1) for c in COMFORT_CHECKS})


# ----------------------------------------------------------------------------------------------- history


def _interp_states(times_us: np.ndarray, knots_us: np.ndarray, states: np.ndarray) -> np.ndarray:
    """Linear interpolation of state rows in time; heading unwrapped, interpolated and wrapped."""
    out = np.empty((len(times_us), states.shape[1]))
    for c in range(states.shape[1]):
        col = np.unwrap(states[:, c]) if c == StateIndex.HEADING else states[:, c]
        out[:, c] = np.interp(times_us, knots_us, col)
    h = out[:, StateIndex.HEADING]
    out[:, StateIndex.HEADING] = wrap_heading(h)
    return out


def history_states(past: PastTrajectory | None, dt_s: float = 0.1) -> np.ndarray:
    """The past states that v2 history comfort prepends, (H, 11) (v2 golden README, "HC").

    The past (frames before t0, t0 excluded) is sampled every 0.1 s from its first time stamp up to but
    excluding its last, and the last sample is then dropped: frames at -1.5, -1.0, -0.5 s give 9 states
    (-1.5 .. -0.7 s). Time stamps are handled in integer microseconds so that the count is exact.
    """
    if past is None or len(past.times_s) < 2:
        return np.zeros((0, past.states.shape[1] if past is not None else len(StateIndex)))
    knots = np.round(past.times_s * 1e6).astype(np.int64)
    step = int(round(dt_s * 1e6))
    sample = np.arange(knots[0], knots[-1], step, dtype=np.int64)[:-1]
    return _interp_states(sample.astype(np.float64), knots.astype(np.float64), past.states)


def history_comfort(states: np.ndarray, history: np.ndarray, dt_s: float, flt: ComfortFilter,
                    bounds: ComfortBounds) -> ComfortResult:
    """HC: the comfort checks over [history, simulated states] treated as uniform at 0.1 s (ref 3.2).

    With no history, HC is 1 (the official code skips the check).
    """
    P = states.shape[0]
    if len(history) == 0:
        one = np.ones(P, dtype=bool)
        nan = np.full(P, np.nan)
        return ComfortResult(np.ones(P), {c: one for c in COMFORT_CHECKS}, {c: nan for c in COMFORT_CHECKS},
                             {c: nan for c in COMFORT_CHECKS})
    padded = np.concatenate([np.broadcast_to(history, (P,) + history.shape), states], axis=1)
    return comfort(padded, dt_s, flt, bounds)


# ----------------------------------------------------------------------------------------------- EC


def _ec_signals(states: np.ndarray, dt_s: float, cfg: ExtendedComfortConfig) -> list[np.ndarray]:
    n = states.shape[-2]
    t = time_points(n, dt_s)
    mag = np.hypot(states[..., StateIndex.ACCELERATION_X], states[..., StateIndex.ACCELERATION_Y])
    acc = _smooth(mag, cfg.accel_window, cfg.poly, 8)
    jerk = np.round(approximate_derivative(acc, t, cfg.jerk_window, cfg.poly, 1), 8)
    heading = phase_unwrap(states[..., StateIndex.HEADING])
    yaw_rate = np.round(approximate_derivative(heading, t, cfg.yaw_window, cfg.poly, 1), 8)
    yaw_accel = np.round(approximate_derivative(heading, t, cfg.yaw_window, cfg.poly, 2), 8)
    return [acc, jerk, yaw_rate, yaw_accel]


def extended_comfort(current: np.ndarray, previous: np.ndarray, frame_gap_s: float, dt_s: float,
                     cfg: ExtendedComfortConfig) -> np.ndarray:
    """EC per proposal from the current and the previous frame's simulated plans, (P, T, 11) each (ref 3.2).

    The overlap offset is o = round(gap / dt); current states [0 .. T-1-o] and previous states [o .. T-1] cover
    the same absolute times. EC = 1 iff the RMS difference of acceleration magnitude, jerk, yaw rate and yaw
    acceleration are all within their thresholds.
    """
    if not 0.0 < frame_gap_s < cfg.max_frame_gap_s:
        raise ValueError(f"frame gap {frame_gap_s} s is outside (0, {cfg.max_frame_gap_s}) s")
    if current.shape != previous.shape:
        raise ValueError(f"current states {current.shape} and previous states {previous.shape} differ in shape")
    T = current.shape[-2]
    o = int(round(frame_gap_s / dt_s))
    a = _ec_signals(current[..., : T - o, :], dt_s, cfg)
    b = _ec_signals(previous[..., o:, :], dt_s, cfg)
    limits = (cfg.max_accel_rms, cfg.max_jerk_rms, cfg.max_yaw_rate_rms, cfg.max_yaw_accel_rms)
    ok = np.ones(current.shape[0], dtype=bool)
    for sa, sb, lim in zip(a, b, limits):
        rms = np.sqrt(np.mean((sa - sb) ** 2, axis=-1))
        ok &= rms <= lim
    return ok.astype(np.float64)
