"""Ego vehicle geometry (nuPlan Pacifica) and the 11-entry ego state layout shared by the world and the scorer."""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class StateIndex(IntEnum):
    """Columns of an ego state row (nuPlan/PDM `StateIndex`); pose is the rear axle, global frame."""

    X = 0  # [m]
    Y = 1  # [m]
    HEADING = 2  # [rad]
    VELOCITY_X = 3  # [m/s] ego frame
    VELOCITY_Y = 4  # [m/s] ego frame
    ACCELERATION_X = 5  # [m/s^2] ego frame
    ACCELERATION_Y = 6  # [m/s^2] ego frame
    STEERING_ANGLE = 7  # [rad]
    STEERING_RATE = 8  # [rad/s]
    ANGULAR_VELOCITY = 9  # [rad/s]
    ANGULAR_ACCELERATION = 10  # [rad/s^2]


STATE_DIM = len(StateIndex)


@dataclass(frozen=True)
class VehicleParameters:
    """Rigid-body dimensions of the ego; defaults are nuPlan's Chrysler Pacifica (navsim-reference.md 2.2)."""

    width: float = 2.297  # [m]
    front_length: float = 4.049  # rear axle -> front bumper [m]
    rear_length: float = 1.127  # rear axle -> rear bumper [m]
    wheel_base: float = 3.089  # [m]
    rear_axle_to_center: float = 1.461  # [m]

    @property
    def length(self) -> float:
        return self.front_length + self.rear_length

    @property
    def half_length(self) -> float:
        return self.length / 2.0

    @property
    def half_width(self) -> float:
        return self.width / 2.0


PACIFICA = VehicleParameters()
