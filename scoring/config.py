"""Weights, thresholds and step counts of the PDM score (NAVSIM v1.1 PDMS and v2 EPDMS), in one place.

Every number carries its unit and the section of ``shared/docs/navsim-reference.md`` (or the golden README)
that it comes from. The scorer reads nothing else; ``config_for(metric)`` is the only way to get a config.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

METRIC_V1 = "pdms-v1.1"
METRIC_V2 = "epdms-v2"
METRICS = (METRIC_V1, METRIC_V2)

RED_LIGHT_TOKEN = "red_light"  # substring that marks a red-light obstacle in the observation (ref 3.1)

# Sub-score names, in the order of the official result row.
V1_SUBSCORES = ("NC", "DAC", "DDC", "TTC", "EP", "C")
V2_SUBSCORES = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC")
V2_FILTERED = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC")  # columns the human filter may set to 1


@dataclass(frozen=True)
class ComfortBounds:
    """Open intervals the six nuPlan comfort signals must stay in (ref 2.8; nuPlan metric configs)."""

    min_lon_accel: float = -4.05  # [m/s^2]
    max_lon_accel: float = 2.40  # [m/s^2]
    max_abs_lat_accel: float = 4.89  # [m/s^2]
    max_abs_mag_jerk: float = 8.37  # [m/s^3]
    max_abs_lon_jerk: float = 4.13  # [m/s^3]
    max_abs_yaw_accel: float = 1.93  # [rad/s^2]
    max_abs_yaw_rate: float = 0.95  # [rad/s]


@dataclass(frozen=True)
class ComfortFilter:
    """Savitzky-Golay settings of one comfort extraction variant (ref 2.8 for v1.1, 3.1 for v2)."""

    accel_window: int | None  # smoothing window of lon/lat accel; None = the whole series (v1.1: 41)
    accel_poly: int = 2
    jerk_smooth_window: int = 8  # smoothing of the signal whose derivative is the jerk
    jerk_window: int | None = None  # derivative window; None = the whole series (v1.1: 41), v2: 15
    jerk_poly: int = 2
    yaw_window: int = 5  # both yaw derivatives (the caller's window argument is ignored upstream)
    yaw_rate_poly: int = 2
    yaw_accel_poly: int = 3
    center_shift: bool = False  # v2: move lon/lat accel to the box centre first (ref 3.1)
    decimals: int = 8  # every filtered series is rounded to this many decimals


COMFORT_V1 = ComfortFilter(accel_window=None, jerk_window=None)
COMFORT_V2 = ComfortFilter(accel_window=8, jerk_window=15, center_shift=True)


@dataclass(frozen=True)
class ExtendedComfortConfig:
    """Two-frame extended comfort (EC) thresholds on the RMS difference of two plans (ref 3.2)."""

    max_accel_rms: float = 0.7  # [m/s^2]
    max_jerk_rms: float = 0.5  # [m/s^3]
    max_yaw_rate_rms: float = 0.1  # [rad/s]
    max_yaw_accel_rms: float = 0.1  # [rad/s^2]
    accel_window: int = 8
    jerk_window: int = 15
    yaw_window: int = 5
    poly: int = 2  # polyorder of every EC filter, yaw acceleration included (ref 3.2)
    max_frame_gap_s: float = 0.55  # [s] predecessor frame must be closer than this (ref 3.4)


@dataclass(frozen=True)
class ScorerConfig:
    """Everything that distinguishes the v1.1 PDMS from the v2 EPDMS scorer."""

    metric: str
    num_poses: int = 40  # simulated poses after t0 (ref 2.1: 40 x 0.1 s)
    dt_s: float = 0.1  # [s] simulation / scoring step
    collision_stopped_speed: float = 5e-2  # [m/s] nuPlan collision typing: ego / track "stopped" (ref 2.5)
    ttc_stopped_speed: float = 5e-3  # [m/s] TTC skips ego steps slower than this (ref 2.7)
    ttc_future_steps: tuple[int, ...] = (0, 3, 6, 9)  # projection offsets [steps] (ref 2.7)
    ttc_last_ego_step: int = 40  # last ego step evaluated by TTC (v1.1: 40; v2: 31, ref 3.1)
    observation_steps: int = 51  # observation steps the scorer reads (v1.1: 0..50; v2: 0..40)
    ahead_angle_deg: float = 30.0  # [deg] "ahead" cone of TTC (ref 2.7)
    behind_angle_deg: float = 150.0  # [deg] "behind" test of NC and TTC (ref 2.5)
    progress_distance_threshold: float = 5.0  # [m] EP normalisation threshold (ref 2.9)
    ep_masked: bool = True  # v1.1: EP numerator = progress * multipliers; v2: raw progress, clipped (ref 3.1)
    ddc_horizon_s: float = 1.0  # [s] DDC sliding window (ref 2.10)
    ddc_compliance_threshold: float = 2.0  # [m] window maximum below this: DDC 1
    ddc_violation_threshold: float = 6.0  # [m] below this: DDC 0.5, else 0
    ddc_skip_intersection: bool = False  # v2: steps with the centre in an intersection contribute 0 (ref 3.2)
    lk_max_lateral_deviation: float = 0.5  # [m] (ref 3.2)
    lk_max_time_s: float = 2.0  # [s] -> ceil(2.0 / 0.1) = 20 steps
    log_replay_remove_t0_overlaps: bool = False  # v2 non-reactive policy (ref 3.1)
    human_penalty_filter: bool = False  # v2 scorer/pdm_scorer.yaml (ref 3.3)
    comfort: ComfortFilter = COMFORT_V1
    comfort_bounds: ComfortBounds = field(default_factory=ComfortBounds)
    extended_comfort: ExtendedComfortConfig = field(default_factory=ExtendedComfortConfig)
    # Weights of the weighted (averaged) metrics (ref 2.11 / 3.2).
    progress_weight: float = 5.0
    ttc_weight: float = 5.0
    comfort_weight: float = 2.0  # v1.1 comfort C
    driving_direction_weight: float = 0.0  # v1.1: DDC is reported with weight 0
    lane_keeping_weight: float = 2.0  # v2
    history_comfort_weight: float = 2.0  # v2
    extended_comfort_weight: float = 2.0  # v2; dropped (divisor 14) when EC is NaN

    def __post_init__(self) -> None:
        if self.metric not in METRICS:
            raise ValueError(f"metric {self.metric!r} is not one of {METRICS}")
        if self.ttc_last_ego_step + max(self.ttc_future_steps) >= self.observation_steps:
            raise ValueError(
                f"TTC reaches step {self.ttc_last_ego_step + max(self.ttc_future_steps)}, "
                f"beyond the {self.observation_steps} observation steps"
            )

    @property
    def num_states(self) -> int:
        return self.num_poses + 1

    @property
    def is_v2(self) -> bool:
        return self.metric == METRIC_V2

    @property
    def ddc_window_steps(self) -> int:
        return int(self.ddc_horizon_s / self.dt_s)  # int(1.0 / 0.1) = 10 (ref 2.10)

    @property
    def lk_max_steps(self) -> int:
        return math.ceil(self.lk_max_time_s / self.dt_s)  # ceil(2.0 / 0.1) = 20 (ref 3.2)

    @property
    def subscores(self) -> tuple[str, ...]:
        return V2_SUBSCORES if self.is_v2 else V1_SUBSCORES


def config_for(metric: str) -> ScorerConfig:
    """The official default configuration of one metric version."""
    if metric == METRIC_V1:
        return ScorerConfig(metric=METRIC_V1)
    if metric == METRIC_V2:
        return ScorerConfig(
            metric=METRIC_V2,
            ttc_last_ego_step=31,  # 41 occupancy maps, k + 9 <= 40 (ref 3.1)
            observation_steps=41,
            ep_masked=False,
            ddc_skip_intersection=True,
            log_replay_remove_t0_overlaps=True,
            human_penalty_filter=True,
            comfort=COMFORT_V2,
        )
    raise ValueError(f"metric {metric!r} is not one of {METRICS}")
