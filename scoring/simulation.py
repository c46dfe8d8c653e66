"""PDM simulator: batch LQR tracker + kinematic bicycle model (navsim-reference.md §2.1 step 6, §2.2).

`simulate` rolls N proposals forward 40 Euler steps of 0.1 s from the logged initial ego state, tracking the
poses (columns 0-2) of each proposal's 41 interpolated reference states. Everything is vectorised over N; the
only Python loop runs over the 40 time steps.

The reference fits (speed and curvature profiles) are regularised least-squares problems that the official code
solves through a pseudo-inverse of their normal equations. Here the speed fit reduces to one constant operator
(computed once, by least squares on the stacked regularised system) and the curvature fit is solved per proposal
by a batched QR factorisation of the stacked system; both have full column rank, so the minimiser is the same and
the golden simulated states are reproduced to ~1e-11.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from runtime.contract import wrap_heading
from scenes.vehicle import PACIFICA, STATE_DIM, StateIndex

NUM_SIMULATION_STEPS = 40  # 4 s at 10 Hz (navsim-reference.md §2.1 step 6)


@dataclass(frozen=True)
class TrackerParameters:
    """LQR tracker and bicycle-model settings; defaults are PDM's (navsim-reference.md §2.2)."""

    dt: float = 0.1  # [s] discretisation of tracker and Euler integration
    horizon: int = 10  # [steps] LQR look-ahead (1 s)
    q_longitudinal: float = 10.0  # speed-error weight
    r_longitudinal: float = 1.0  # acceleration weight
    q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0)  # weights on lateral error, heading error, steering
    r_lateral: float = 1.0  # steering-rate weight
    jerk_penalty: float = 1e-4  # speed fit penalty weight (see `_official_jerk_matrix` for what it multiplies)
    curvature_rate_penalty: float = 1e-2  # curvature fit: weight of squared curvature rates
    initial_curvature_penalty: float = 1e-10  # curvature fit: weight of the squared initial curvature
    stopping_velocity: float = 0.2  # [m/s] stopping branch when reference and current speed are both <= this
    stopping_proportional_gain: float = 0.5  # [1/s] stopping branch: a = -gain·(v - v_ref)
    accel_time_constant: float = 0.2  # [s] first-order filter on the acceleration command
    steering_angle_time_constant: float = 0.05  # [s] first-order filter on the steering angle
    max_steering_angle: float = np.pi / 3.0  # [rad] nuPlan kinematic bicycle limit
    wheel_base: float = PACIFICA.wheel_base  # [m] scenes/vehicle.py


DEFAULT_TRACKER = TrackerParameters()


def _official_jerk_matrix(num_rows: int, num_columns: int) -> np.ndarray:
    """Penalty matrix of the speed fit as the official code builds it, over unknowns [v0, a_0, ..., a_{M-2}].

    QUIRK (deviates from navsim-reference.md §2.2, which describes consecutive-acceleration differences):
    NAVSIM's batch `_make_banded_difference_matrix` writes the +1 super-diagonal block first and then the -1
    diagonal block over it, which zeroes every +1 except the one in the last row. The effective penalty is
    therefore sum_{r < R-1} a_r² + (a_{R} - a_{R-1})² with R = num_rows (rows r = 0..R-1 hold -1 at a_r,
    the last row also +1 at a_R). The golden simulated states confirm this: with a true difference penalty
    the states miss them by up to 0.4 (m, m/s, m/s²); with this matrix they match to ~1e-11.
    """
    matrix = np.zeros((num_rows, num_columns))
    rows = np.arange(num_rows)
    matrix[rows, 1 + rows] = -1.0  # column 0 is v0, never penalised
    matrix[num_rows - 1, num_rows + 1] = 1.0
    return matrix


def _integration_matrix(num_displacements: int, dt: float) -> np.ndarray:
    """S (M, M): row i maps [initial value, rates 0..M-2] to the increment over step i.

    S[i, 0] = dt and S[i, 1 + j] = dt² for j < i, i.e. increment_i = (x0 + Σ_{j<i} rate_j·dt)·dt.
    """
    matrix = np.zeros((num_displacements, num_displacements))
    matrix[:, 0] = dt
    rows, columns = np.tril_indices(num_displacements, k=-1)
    matrix[rows, columns + 1] = dt * dt
    return matrix


def _profile_matrix(num_displacements: int, dt: float) -> np.ndarray:
    """C (M, M): profile = C @ [initial value, rates]; profile_k = x0 + Σ_{j<k} rate_j·dt (cumulative sum)."""
    matrix = np.zeros((num_displacements, num_displacements))
    matrix[:, 0] = 1.0
    rows, columns = np.tril_indices(num_displacements, k=-1)
    matrix[rows, columns + 1] = dt
    return matrix


@lru_cache(maxsize=8)
def _speed_fit_operator(num_displacements: int, dt: float, jerk_penalty: float) -> np.ndarray:
    """Constant matrix (M, M) mapping along-heading displacements to the fitted speed profile.

    With unit direction rows (cos h_i, sin h_i), AᵀA = SᵀS and Aᵀy = Sᵀp where p_i is displacement i projected
    on heading h_i, so the regularised fit x = (SᵀS + λPᵀP)⁻¹Sᵀp needs no per-proposal factorisation. The
    operator is obtained from a least-squares solve of the stacked system [S; √λ·P] (better conditioned than
    the official pseudo-inverse of the normal equations; same minimiser, as the system has full column rank).
    """
    design = _integration_matrix(num_displacements, dt)
    penalty = np.sqrt(jerk_penalty) * _official_jerk_matrix(num_displacements - 2, num_displacements)
    stacked = np.concatenate([design, penalty], axis=0)
    rhs = np.concatenate([np.eye(num_displacements), np.zeros((penalty.shape[0], num_displacements))], axis=0)
    solution_operator = np.linalg.lstsq(stacked, rhs, rcond=None)[0]  # (M unknowns, M displacements)
    operator = _profile_matrix(num_displacements, dt) @ solution_operator
    operator.setflags(write=False)
    return operator


def rowwise_apply(x: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``x @ matrix.T`` for rows x (..., K) and a constant (J, K) matrix, with a fixed summation order.

    BLAS picks its kernel (gemv for one row, gemm blocks for many) and its SIMD path by shape and CPU, so a
    row's result would depend on the other rows in the batch by a few ulps on some machines. Here every row
    is reduced on its own by numpy's pairwise sum over K, whatever the batch size or CPU (batch invariance,
    README "Numerical guarantees"); the cost is negligible at these sizes (K <= 40).
    """
    return np.sum(x[..., None, :] * matrix, axis=-1)


def _exclusive_cumsum(x: np.ndarray) -> np.ndarray:
    """Σ_{i<j} x_i along the last axis (sequential order, so independent of the batch)."""
    out = np.zeros_like(x)
    np.cumsum(x[..., :-1], axis=-1, out=out[..., 1:])
    return out


def _solve_stacked_batch(design_rows: np.ndarray, targets: np.ndarray, penalty_sqrt: np.ndarray) -> np.ndarray:
    """argmin |A x - y|² + |diag(w) x|² for a batch: A (N, M, U), y (N, M), w (U,) -> x (N, U).

    Uses the R factor of the batched QR of the augmented stacked matrix [[A, y]; [diag(w), 0]]: its leading
    U×U block is R_A and its last column holds Qᵀy, so x = R_A⁻¹(Qᵀy) by back substitution, without forming
    the normal equations.
    """
    batch, rows, unknowns = design_rows.shape
    augmented = np.zeros((batch, rows + unknowns, unknowns + 1))
    augmented[:, :rows, :unknowns] = design_rows
    augmented[:, :rows, unknowns] = targets
    augmented[:, rows + np.arange(unknowns), np.arange(unknowns)] = penalty_sqrt
    r_factor = np.linalg.qr(augmented, mode="r")
    rhs = r_factor[:, :unknowns, unknowns]
    solution = np.zeros((batch, unknowns))
    for row in range(unknowns - 1, -1, -1):
        known = np.einsum("nj,nj->n", r_factor[:, row, row + 1 : unknowns], solution[:, row + 1 :])
        solution[:, row] = (rhs[:, row] - known) / r_factor[:, row, row]
    return solution


def normalize_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap to (-pi, pi] via arctan2, as PDM's `normalize_angle` does for tracker angles (heading errors, fits)."""
    return np.arctan2(np.sin(angle), np.cos(angle))


def fit_reference_profiles(
    poses: np.ndarray, params: TrackerParameters = DEFAULT_TRACKER
) -> tuple[np.ndarray, np.ndarray]:
    """Speed and curvature profiles (N, T-1) fitted to reference poses (N, T, 3) (navsim-reference.md §2.2).

    Speed: Δxy_i ≈ (v0·dt + Σ_{j<i} a_j·dt²)·(cos h_i, sin h_i), penalty as built by `_official_jerk_matrix`.
    Curvature: Δh_i ≈ κ0·v_i·dt + Σ_{j<i} κ̇_j·v_i·dt², penalties on κ̇ and κ0. Profiles are the initial
    value plus the cumulative sum of derivative·dt.
    """
    dt = params.dt
    num_displacements = poses.shape[1] - 1
    num_rates = num_displacements - 1

    # Speed fit, unknowns [v0, a_0 .. a_{M-2}] (M = T-1 displacements).
    headings = poses[:, :-1, 2]
    displacements = np.diff(poses[:, :, :2], axis=1)
    along_heading = displacements[..., 0] * np.cos(headings) + displacements[..., 1] * np.sin(headings)
    speed_profile = rowwise_apply(along_heading, _speed_fit_operator(num_displacements, dt, params.jerk_penalty))

    # Curvature fit: one row per displacement, A = diag(v)·S, unknowns [κ0, κ̇_0 .. κ̇_{M-2}]; each heading
    # increment is wrapped on its own (so a reference crossing ±π gives a small increment, navsim-reference.md §2.2).
    heading_displacements = normalize_angle(np.diff(poses[:, :, 2], axis=1))
    curvature_design = speed_profile[..., None] * _integration_matrix(num_displacements, dt)[None]
    penalty_sqrt = np.sqrt(
        np.concatenate([[params.initial_curvature_penalty], np.full(num_rates, params.curvature_rate_penalty)])
    )
    curvature_solution = _solve_stacked_batch(curvature_design, heading_displacements, penalty_sqrt)
    curvature_profile = rowwise_apply(curvature_solution, _profile_matrix(num_displacements, dt))
    return speed_profile, curvature_profile


def _lateral_lqr(
    lateral_error: np.ndarray,
    heading_error: np.ndarray,
    steering_angle: np.ndarray,
    speed_profile: np.ndarray,
    curvature_window: np.ndarray,
    params: TrackerParameters,
) -> np.ndarray:
    """Steering-rate command (N,) of the one-input lateral LQR over the horizon (navsim-reference.md §2.2).

    The per-step linear system (e_lat += v·dt·e_head; e_head += v·dt·δ/L - v·κ·dt; δ += dt·u), with u held
    over the horizon, composes to x_H = A·x0 + B·u + g. Because A_j is unit upper-triangular, A·x0 + g and B are
    written here as prefix sums over the horizon axis (N, H) instead of a chain of 3×3 products.
    """
    dt, wheel_base, horizon = params.dt, params.wheel_base, params.horizon
    step_length = speed_profile * dt  # (N, H): v_j·dt

    # Row 0: zero-input response A·x0 + g (steering stays δ0; heading error integrates v·dt·δ0/L - v·κ·dt).
    # Row 1: unit-input response B (steering before step j is j·dt; heading error integrates v·dt·δ/L).
    increments = np.stack(
        [
            step_length * (steering_angle[:, None] / wheel_base - curvature_window),
            step_length * (dt / wheel_base * np.arange(horizon, dtype=np.float64)),
        ]
    )  # (2, N, H)
    paths = _exclusive_cumsum(increments)  # heading-error change accumulated before each step j (excl. e_head0)
    lateral = np.sum(step_length * paths, axis=2)  # (2, N)
    final_heading = np.sum(increments, axis=2)

    free_lateral = lateral_error + heading_error * np.sum(step_length, axis=1) + lateral[0]
    # The angle components of A·x0 + g are wrapped (navsim-reference.md §2.2).
    free_heading = normalize_angle(heading_error + final_heading[0])
    input_lateral, input_heading, input_steering = lateral[1], final_heading[1], dt * horizon

    q_lat, q_head, q_steer = params.q_lateral
    numerator = q_lat * input_lateral * free_lateral + q_head * input_heading * free_heading
    if q_steer != 0.0:  # PDM's weight is 0, which makes the (wrapped) steering term vanish
        numerator = numerator + q_steer * input_steering * normalize_angle(steering_angle)
    denominator = q_lat * input_lateral**2 + q_head * input_heading**2 + q_steer * input_steering**2 + params.r_lateral
    return -numerator / denominator


def _propagate(
    state: np.ndarray, accel_command: np.ndarray, steering_rate_command: np.ndarray, params: TrackerParameters
) -> np.ndarray:
    """One Euler step of the kinematic bicycle with first-order command filters (navsim-reference.md §2.2)."""
    dt, wheel_base = params.dt, params.wheel_base
    heading = state[:, StateIndex.HEADING]
    speed = state[:, StateIndex.VELOCITY_X]
    steering = state[:, StateIndex.STEERING_ANGLE]
    accel = state[:, StateIndex.ACCELERATION_X]

    filtered_accel = accel + dt / (dt + params.accel_time_constant) * (accel_command - accel)
    ideal_steering = steering + dt * steering_rate_command
    filtered_steering = steering + dt / (dt + params.steering_angle_time_constant) * (ideal_steering - steering)
    steering_rate = (filtered_steering - steering) / dt

    new = np.zeros_like(state)
    new[:, StateIndex.X] = state[:, StateIndex.X] + speed * np.cos(heading) * dt
    new[:, StateIndex.Y] = state[:, StateIndex.Y] + speed * np.sin(heading) * dt
    # Heading uses the *old* steering angle (the propagating state keeps it; navsim-reference.md §2.2) and is
    # wrapped to [-pi, pi) like nuPlan's `principal_value`.
    new[:, StateIndex.HEADING] = wrap_heading(heading + speed * np.tan(steering) / wheel_base * dt)
    new[:, StateIndex.VELOCITY_X] = speed + filtered_accel * dt
    # VELOCITY_Y, ACCELERATION_Y stay 0: the logged vy, ay survive only in state 0 (navsim-reference.md §2.2).
    new[:, StateIndex.ACCELERATION_X] = filtered_accel
    new_steering = np.clip(
        steering + steering_rate * dt, -params.max_steering_angle, params.max_steering_angle
    )
    new[:, StateIndex.STEERING_ANGLE] = new_steering
    new[:, StateIndex.STEERING_RATE] = steering_rate
    yaw_rate = new[:, StateIndex.VELOCITY_X] * np.tan(new_steering) / wheel_base
    new[:, StateIndex.ANGULAR_VELOCITY] = yaw_rate
    new[:, StateIndex.ANGULAR_ACCELERATION] = (yaw_rate - state[:, StateIndex.ANGULAR_VELOCITY]) / dt
    return new


def simulate(
    initial_state: np.ndarray, reference_states: np.ndarray, params: TrackerParameters = DEFAULT_TRACKER
) -> np.ndarray:
    """Simulate N proposals (N, 41, 11) from the initial ego state (11,) -> simulated states (N, 41, 11).

    Only the poses (columns 0-2) of `reference_states` are read. Row 0 of the output is the initial state; rows
    1..40 follow the LQR tracker and the kinematic bicycle at `params.dt` (navsim-reference.md §2.1 step 6, §2.2).
    """
    state0 = np.asarray(initial_state, dtype=np.float64)
    if state0.shape != (STATE_DIM,):
        raise ValueError(f"initial_state must have shape ({STATE_DIM},), got {state0.shape}")
    if not np.all(np.isfinite(state0)):
        raise ValueError("initial_state must contain only finite values")
    reference = np.asarray(reference_states, dtype=np.float64)
    expected = f"(N, {NUM_SIMULATION_STEPS + 1}, {STATE_DIM})"
    if reference.ndim != 3 or reference.shape[1:] != (NUM_SIMULATION_STEPS + 1, STATE_DIM):
        raise ValueError(f"reference_states must have shape {expected}, got {reference.shape}")
    poses = reference[:, :, : StateIndex.HEADING + 1]
    if not np.all(np.isfinite(poses)):
        raise ValueError("reference_states must contain finite poses (columns 0-2)")

    num_proposals = reference.shape[0]
    horizon = params.horizon
    states = np.zeros((num_proposals, NUM_SIMULATION_STEPS + 1, STATE_DIM), dtype=np.float64)
    states[:, 0] = state0
    if num_proposals == 0:
        return states

    speed_profile, curvature_profile = fit_reference_profiles(poses, params)
    last = speed_profile.shape[1] - 1
    # Curvature window κ[k : k+H] padded with the profile's last value.
    padded_curvature = np.concatenate(
        [curvature_profile, np.repeat(curvature_profile[:, -1:], horizon, axis=1)], axis=1
    )
    horizon_steps = np.arange(horizon, dtype=np.float64)
    longitudinal_b = horizon * params.dt  # one-step LQR input gain: speed after H steps at constant a
    longitudinal_gain = longitudinal_b * params.q_longitudinal / (
        longitudinal_b**2 * params.q_longitudinal + params.r_longitudinal
    )

    sin_reference, cos_reference = np.sin(poses[:, :, 2]), np.cos(poses[:, :, 2])

    for step in range(NUM_SIMULATION_STEPS):
        current = states[:, step]
        speed = current[:, StateIndex.VELOCITY_X]
        # Reference speed H steps ahead, clamped to the profile's last entry (index 39 of 40).
        reference_speed = speed_profile[:, min(step + horizon, last)]
        stopping = (reference_speed <= params.stopping_velocity) & (speed <= params.stopping_velocity)
        speed_error = speed - reference_speed
        accel_command = np.where(
            stopping, -params.stopping_proportional_gain * speed_error, -longitudinal_gain * speed_error
        )

        # Lateral state against the reference pose of this step.
        dx = current[:, StateIndex.X] - poses[:, step, 0]
        dy = current[:, StateIndex.Y] - poses[:, step, 1]
        lateral_error = -dx * sin_reference[:, step] + dy * cos_reference[:, step]
        heading_error = normalize_angle(current[:, StateIndex.HEADING] - poses[:, step, 2])
        horizon_speeds = speed[:, None] + accel_command[:, None] * params.dt * horizon_steps
        steering_rate_command = _lateral_lqr(
            lateral_error,
            heading_error,
            current[:, StateIndex.STEERING_ANGLE],
            horizon_speeds,
            padded_curvature[:, step : step + horizon],
            params,
        )
        steering_rate_command = np.where(stopping, 0.0, steering_rate_command)
        states[:, step + 1] = _propagate(current, accel_command, steering_rate_command, params)
    return states
