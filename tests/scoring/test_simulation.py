"""Trajectory interpolation and PDM simulator against the official golden sets, plus definition tests.

Golden data: `shared/golden/pdms-v1.1` and `shared/golden/epdms-v2` (READMEs there). Tolerances are the
READMEs': interpolated `input_states` 1e-9, simulated states 1e-6 absolute.
"""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from scenes.vehicle import PACIFICA, STATE_DIM, StateIndex
from scoring.golden import require_golden_dir
from scoring.simulation import DEFAULT_TRACKER, fit_reference_profiles, simulate
from scoring.trajectory import (
    candidate_input_states,
    candidate_knot_times_us,
    interpolate_states,
    local_to_global,
    reference_input_states,
    sample_times_us,
)

INPUT_TOLERANCE = 1e-9
STATE_TOLERANCE = 1e-6


V1_FILES = sorted(require_golden_dir("pdms-v1.1").glob("*.json"))
V2_FILES = sorted(require_golden_dir("epdms-v2").glob("*.json"))
KNOT0_FILES = sorted(require_golden_dir("pdms-v1.1-knot0").glob("*.json"))


@lru_cache(maxsize=None)
def _load(path: Path) -> dict:
    return json.loads(path.read_text())


def _ego_state(inputs: dict) -> np.ndarray:
    """Initial ego state: inputs.ego {x, y, heading, vx, vy, ax, ay}, the other four entries 0."""
    ego = inputs["ego"]
    state = np.zeros(STATE_DIM)
    state[: StateIndex.ACCELERATION_Y + 1] = [ego[k] for k in ("x", "y", "heading", "vx", "vy", "ax", "ay")]
    return state


def _reference_poses(inputs: dict) -> np.ndarray:
    reference = inputs["reference_trajectory"]
    return np.stack([reference["x"], reference["y"], reference["heading"]], axis=-1)


def _candidates(data: dict) -> tuple[list[str], np.ndarray]:
    names = list(data["results"])
    return names, np.array([data["inputs"]["candidates"][name] for name in names], dtype=np.float64)


def _max_error(actual: np.ndarray, expected: object) -> float:
    expected_array = np.asarray(expected, dtype=np.float64)
    assert actual.shape == expected_array.shape
    return float(np.max(np.abs(actual - expected_array)))


def _ids(files: list[Path]) -> list[str]:
    return [path.stem for path in files]


# --------------------------------------------------------------------------------------------- golden v1.1
@pytest.mark.parametrize("path", V1_FILES, ids=_ids(V1_FILES))
def test_v11_timing(path: Path) -> None:
    data = _load(path)
    t0 = data["inputs"]["t0_us"]
    assert sample_times_us(t0).tolist() == data["timing"]["sample_times_us"]
    assert candidate_knot_times_us(t0).tolist() == data["timing"]["candidate_knot_times_us"]


@pytest.mark.parametrize("path", V1_FILES, ids=_ids(V1_FILES))
def test_v11_candidate_input_states(path: Path) -> None:
    data = _load(path)
    names, poses = _candidates(data)
    states = candidate_input_states(_ego_state(data["inputs"]), data["inputs"]["t0_us"], poses)
    for index, name in enumerate(names):
        error = _max_error(states[index], data["results"][name]["input_states"])
        assert error <= INPUT_TOLERANCE, f"{name}: {error}"


@pytest.mark.parametrize("path", V1_FILES, ids=_ids(V1_FILES))
def test_v11_reference_input_states(path: Path) -> None:
    data = _load(path)
    inputs = data["inputs"]
    reference = inputs["reference_trajectory"]
    # The golden run's knots: the initial ego state at knot 0 (its pose is the ego pose), informational vx / ax.
    knots = np.zeros((51, STATE_DIM))
    knots[:, :3] = _reference_poses(inputs)
    knots[:, StateIndex.VELOCITY_X], knots[:, StateIndex.ACCELERATION_X] = reference["vx"], reference["ax"]
    knots[0] = _ego_state(inputs)
    states = reference_input_states(inputs["t0_us"], knots)
    assert _max_error(states, data["reference"]["input_states"]) <= INPUT_TOLERANCE
    # Poses alone (a real cache's knots have zero velocity / acceleration): the poses are the same.
    poses_only = reference_input_states(inputs["t0_us"], _reference_poses(inputs))
    expected = np.asarray(data["reference"]["input_states"])
    assert _max_error(poses_only[:, :3], expected[:, :3]) <= INPUT_TOLERANCE
    np.testing.assert_array_equal(poses_only[:, 3:], 0.0)


@pytest.mark.parametrize("path", KNOT0_FILES, ids=_ids(KNOT0_FILES))
def test_v11_reference_knot0_off_the_ego_pose(path: Path) -> None:
    """A real cache's knot 0 is PDM-Closed's path pose, not the ego pose: it is tracked as stored."""
    data = _load(path)
    inputs = data["inputs"]
    poses = _reference_poses(inputs)
    ego = _ego_state(inputs)
    assert not np.array_equal(poses[0], ego[:3])
    states = reference_input_states(inputs["t0_us"], poses)
    assert _max_error(states, data["reference"]["input_states"]) <= INPUT_TOLERANCE
    names, cand = _candidates(data)
    simulated = simulate(ego, np.concatenate([states[None], candidate_input_states(ego, inputs["t0_us"], cand)]))
    for name in names:
        ref_states = data["results"][name]["reference_in_pair"]["simulated_states"]
        assert _max_error(simulated[0], ref_states) <= STATE_TOLERANCE, name


@pytest.mark.parametrize("path", V1_FILES, ids=_ids(V1_FILES))
def test_v11_simulated_states_from_our_interpolation(path: Path) -> None:
    data = _load(path)
    inputs = data["inputs"]
    ego = _ego_state(inputs)
    names, poses = _candidates(data)
    reference = reference_input_states(inputs["t0_us"], _reference_poses(inputs))
    proposals = np.concatenate([reference[None], candidate_input_states(ego, inputs["t0_us"], poses)])
    simulated = simulate(ego, proposals)
    for index, name in enumerate(names):
        result = data["results"][name]
        error = _max_error(simulated[index + 1], result["simulated_states"])
        assert error <= STATE_TOLERANCE, f"{name}: {error}"
        error = _max_error(simulated[0], result["reference_in_pair"]["simulated_states"])
        assert error <= STATE_TOLERANCE, f"reference in pair with {name}: {error}"


@pytest.mark.parametrize("path", V1_FILES, ids=_ids(V1_FILES))
def test_v11_simulated_states_from_golden_inputs(path: Path) -> None:
    """The simulator in isolation: fed the official input_states (README 'Recommended comparison tolerances')."""
    data = _load(path)
    names = list(data["results"])
    proposals = np.array(
        [data["reference"]["input_states"]] + [data["results"][name]["input_states"] for name in names]
    )
    simulated = simulate(_ego_state(data["inputs"]), proposals)
    for index, name in enumerate(names):
        assert _max_error(simulated[index + 1], data["results"][name]["simulated_states"]) <= STATE_TOLERANCE
        assert _max_error(simulated[0], data["results"][name]["reference_in_pair"]["simulated_states"]) <= (
            STATE_TOLERANCE
        )


# ----------------------------------------------------------------------------------------------- golden v2
@pytest.mark.parametrize("path", V2_FILES, ids=_ids(V2_FILES))
def test_v2_simulated_states(path: Path) -> None:
    data = _load(path)
    inputs = data["inputs"]
    ego, t0 = _ego_state(inputs), inputs["t0_us"]
    names, poses = _candidates(data)
    reference = reference_input_states(t0, _reference_poses(inputs))
    proposals = np.concatenate([reference[None], candidate_input_states(ego, t0, poses)])
    simulated = simulate(ego, proposals)
    human = None
    if inputs["human_trajectory"] is not None:
        human_poses = np.asarray(inputs["human_trajectory"], dtype=np.float64)[None]
        human = simulate(ego, candidate_input_states(ego, t0, human_poses))[0]  # the filter simulates it alone
    for index, name in enumerate(names):
        result = data["results"][name]
        error = _max_error(simulated[index + 1], result["simulated_states"])
        assert error <= STATE_TOLERANCE, f"{name}: {error}"
        error = _max_error(simulated[0], result["reference_in_pair"]["simulated_states"])
        assert error <= STATE_TOLERANCE, f"reference in pair with {name}: {error}"
        human_result = result["human_filter"]["human"]
        if human_result is not None and human_result.get("simulated_states") is not None:
            assert human is not None
            error = _max_error(human, human_result["simulated_states"])
            assert error <= STATE_TOLERANCE, f"human with {name}: {error}"


def test_v2_set_has_human_cases() -> None:
    """Guard against the human comparison silently never running."""
    with_human = [
        path
        for path in V2_FILES
        if any(r["human_filter"]["human"] is not None for r in _load(path)["results"].values())
    ]
    assert with_human


# ------------------------------------------------------------------------------------------ definition tests
def _straight_reference(speed: float, heading: float, origin: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """(1, 41, 11) reference states driving straight at constant speed from `origin`."""
    times = 0.1 * np.arange(41)
    reference = np.zeros((1, 41, STATE_DIM))
    reference[0, :, 0] = origin[0] + speed * times * np.cos(heading)
    reference[0, :, 1] = origin[1] + speed * times * np.sin(heading)
    reference[0, :, 2] = heading
    return reference


def _initial_state(x: float = 0.0, y: float = 0.0, heading: float = 0.0, speed: float = 0.0) -> np.ndarray:
    state = np.zeros(STATE_DIM)
    state[[StateIndex.X, StateIndex.Y, StateIndex.HEADING, StateIndex.VELOCITY_X]] = [x, y, heading, speed]
    return state


def test_straight_constant_speed_is_tracked() -> None:
    heading = 0.7
    reference = _straight_reference(12.0, heading, origin=(600000.0, 4100000.0))
    simulated = simulate(_initial_state(600000.0, 4100000.0, heading, 12.0), reference)[0]
    assert np.max(np.hypot(*(simulated[:, :2] - reference[0, :, :2]).T)) < 0.03
    assert np.max(np.abs(simulated[:, StateIndex.VELOCITY_X] - 12.0)) < 1e-6
    assert np.max(np.abs(simulated[:, StateIndex.HEADING] - heading)) < 1e-9


def test_speed_fit_of_constant_speed_is_exact() -> None:
    speed_profile, curvature_profile = fit_reference_profiles(_straight_reference(8.0, -2.0)[:, :, :3])
    assert speed_profile.shape == curvature_profile.shape == (1, 40)
    np.testing.assert_allclose(speed_profile, 8.0, atol=1e-9)
    np.testing.assert_allclose(curvature_profile, 0.0, atol=1e-9)


def test_stopping_branch_holds_a_stopped_car() -> None:
    reference = np.zeros((1, 41, STATE_DIM))
    reference[0, :, :3] = [5.0, -3.0, 1.2]
    simulated = simulate(_initial_state(5.0, -3.0, 1.2, 0.0), reference)[0]
    np.testing.assert_allclose(simulated[:, :3], reference[0, :, :3], rtol=0.0, atol=1e-12)  # heading re-wrapped
    np.testing.assert_array_equal(simulated[:, 3:], 0.0)


def test_stopping_branch_is_a_proportional_brake() -> None:
    """Slow car, stopped reference: a_cmd = -0.5·v, filtered by dt / (dt + 0.2), no steering."""
    reference = np.zeros((1, 41, STATE_DIM))
    initial = _initial_state(speed=0.15)
    simulated = simulate(initial, reference)[0]
    dt = DEFAULT_TRACKER.dt
    gain = dt / (dt + DEFAULT_TRACKER.accel_time_constant)
    expected_accel = gain * (-DEFAULT_TRACKER.stopping_proportional_gain * 0.15)
    assert simulated[1, StateIndex.ACCELERATION_X] == pytest.approx(expected_accel, abs=1e-15)
    assert simulated[1, StateIndex.VELOCITY_X] == pytest.approx(0.15 + dt * expected_accel, abs=1e-15)
    np.testing.assert_array_equal(simulated[1:, StateIndex.STEERING_ANGLE], 0.0)
    assert np.all(np.diff(simulated[:, StateIndex.VELOCITY_X]) < 0.0)


def test_lateral_velocity_and_acceleration_are_zero_after_row_zero() -> None:
    initial = _initial_state(speed=10.0)
    initial[[StateIndex.VELOCITY_Y, StateIndex.ACCELERATION_X, StateIndex.ACCELERATION_Y]] = [0.4, -1.0, 2.5]
    poses = np.array([[[5.0 * k, 0.3 * k * k, 0.1 * k] for k in range(1, 9)]])
    simulated = simulate(initial, candidate_input_states(initial, 1_000_000, poses))[0]
    np.testing.assert_array_equal(simulated[0], initial)
    np.testing.assert_array_equal(simulated[1:, StateIndex.VELOCITY_Y], 0.0)
    np.testing.assert_array_equal(simulated[1:, StateIndex.ACCELERATION_Y], 0.0)
    assert np.any(simulated[1:, StateIndex.STEERING_ANGLE] != 0.0)


def test_heading_stays_wrapped_across_pi() -> None:
    """A left turn through heading ±pi: headings stay in [-pi, pi) and follow the turn (with the lag of a car
    that starts with zero steering on the curve)."""
    radius, speed, start = 60.0, 10.0, 2.8
    angles = start + speed / radius * 0.1 * np.arange(41)
    reference = np.zeros((1, 41, STATE_DIM))
    reference[0, :, 0] = radius * np.sin(angles)
    reference[0, :, 1] = -radius * np.cos(angles)
    reference[0, :, 2] = np.mod(angles + np.pi, 2 * np.pi) - np.pi
    initial = _initial_state(*reference[0, 0, :3], speed)
    simulated = simulate(initial, reference)[0]
    headings = simulated[:, StateIndex.HEADING]
    assert np.all(headings >= -np.pi) and np.all(headings < np.pi)
    assert headings[-1] < 0.0 < headings[0]  # crossed +pi -> -pi
    heading_error = np.angle(np.exp(1j * (headings - reference[0, :, 2])))
    assert np.max(np.abs(heading_error)) < 0.1
    assert np.max(np.hypot(*(simulated[:, :2] - reference[0, :, :2]).T)) < 1.0


def test_steering_angle_is_clipped() -> None:
    reference = _straight_reference(5.0, np.pi / 2, origin=(0.0, 0.0))  # 90° off the initial heading
    simulated = simulate(_initial_state(speed=5.0), reference)[0]
    assert np.max(np.abs(simulated[:, StateIndex.STEERING_ANGLE])) <= DEFAULT_TRACKER.max_steering_angle
    yaw_rate = simulated[:, StateIndex.VELOCITY_X] * np.tan(simulated[:, StateIndex.STEERING_ANGLE])
    np.testing.assert_allclose(simulated[1:, StateIndex.ANGULAR_VELOCITY], yaw_rate[1:] / PACIFICA.wheel_base)


def test_batch_equals_single_proposals() -> None:
    rng = np.random.default_rng(7)
    initial = _initial_state(100.0, -50.0, 0.3, 9.0)
    initial[StateIndex.ACCELERATION_X] = 0.5
    times = 0.5 * np.arange(1, 9)
    poses = np.zeros((12, 8, 3))
    poses[:, :, 0] = rng.uniform(0.0, 2.0, (12, 1)) * 9.0 * times
    poses[:, :, 1] = rng.normal(0.0, 0.3, (12, 1)) * times**2
    poses[:, :, 2] = rng.normal(0.0, 0.1, (12, 1)) * times
    poses[0] = 0.0  # a standstill proposal (stopping branch) in the same batch
    proposals = candidate_input_states(initial, 1_234_567, poses)
    together = simulate(initial, proposals)
    for index in range(len(poses)):
        alone = simulate(initial, proposals[index : index + 1])[0]
        np.testing.assert_allclose(together[index], alone, rtol=0.0, atol=1e-12)


# ---------------------------------------------------------------------------------- interpolation basics
def test_local_to_global_composition() -> None:
    origin = np.array([10.0, 20.0, np.pi / 2])
    poses = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, np.pi]])
    result = local_to_global(poses, origin)
    np.testing.assert_allclose(result[:, :2], [[10.0, 21.0], [8.0, 20.0]], atol=1e-12)
    np.testing.assert_allclose(result[:, 2], [np.pi / 2, -np.pi / 2], atol=1e-12)


def test_sample_times_truncate_like_the_official_code() -> None:
    t0 = 1_617_565_579_283_573
    expected = [int((0.1 * k + t0 * 1e-6) * 1e6) for k in range(41)]
    assert sample_times_us(t0).tolist() == expected
    assert candidate_knot_times_us(t0).tolist() == [t0] + [int((t0 * 1e-6 + 0.5 * j) * 1e6) for j in range(1, 9)]


def test_interpolation_unwraps_heading_and_clips_times() -> None:
    knots = np.array([0, 100, 200], dtype=np.int64)
    states = np.zeros((1, 3, STATE_DIM))
    states[0, :, StateIndex.HEADING] = [3.0, -3.0, -2.9]  # crosses +pi between knots 0 and 1
    states[0, :, StateIndex.VELOCITY_X] = [1.0, 3.0, 5.0]
    states[0, :, StateIndex.STEERING_RATE] = 7.0  # not interpolated: zero in the output
    result = interpolate_states(knots, states, np.array([-50, 50, 150, 400], dtype=np.int64))[0]
    np.testing.assert_allclose(result[:, StateIndex.VELOCITY_X], [1.0, 2.0, 4.0, 5.0])
    midway = np.mod(3.0 + (2 * np.pi - 6.0) / 2 + np.pi, 2 * np.pi) - np.pi
    np.testing.assert_allclose(result[1, StateIndex.HEADING], midway, atol=1e-12)
    np.testing.assert_array_equal(result[:, StateIndex.STEERING_RATE], 0.0)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: candidate_input_states(np.zeros(10), 0, np.zeros((2, 8, 3))), "ego_state"),
        (lambda: candidate_input_states(np.zeros(11), 0, np.zeros((8, 3))), "poses_local"),
        (lambda: candidate_input_states(np.zeros(11), 0, np.full((1, 8, 3), np.nan)), "poses_local"),
        (lambda: candidate_input_states(np.zeros(11), 0.5, np.zeros((1, 8, 3))), "t0_us"),
        (lambda: reference_input_states(0, np.zeros((51, 2))), "reference_knots"),
        (lambda: reference_input_states(0, np.zeros((1, 3))), "reference_knots"),
        (lambda: reference_input_states(0.5, np.zeros((51, 3))), "t0_us"),
        (lambda: local_to_global(np.zeros((4, 3)), np.zeros(2)), "origin"),
        (lambda: interpolate_states(np.array([0, 0]), np.zeros((1, 2, 11)), np.array([0])), "knot_times_us"),
        (lambda: simulate(np.zeros(11), np.zeros((2, 40, 11))), "reference_states"),
        (lambda: simulate(np.full(11, np.inf), np.zeros((2, 41, 11))), "initial_state"),
    ],
)
def test_invalid_inputs_are_rejected(call, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call()
