"""What the camera renderer draws: a plain description of the world around the ego, all in the global frame.

The world generator fills these records; the renderer turns them into images. Keeping the contract in its own
module lets either side change without the other.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SURFACE_KINDS = ("road", "intersection", "carpark", "sidewalk")
MARKING_STYLES = ("solid_white", "dashed_white", "solid_yellow", "stop_line")
LIGHT_STATES = ("red", "yellow", "green")


@dataclass(frozen=True)
class Surface:
    """A flat ground polygon (z = 0) such as a road, an intersection or a car park."""

    polygon: np.ndarray  # (K, 2) global [m], ring not repeated
    kind: str  # one of SURFACE_KINDS


@dataclass(frozen=True)
class Marking:
    """A painted line on the ground (z = 0)."""

    polyline: np.ndarray  # (K, 2) global [m]
    style: str  # one of MARKING_STYLES
    width: float = 0.15  # [m]


@dataclass(frozen=True)
class Box:
    """An object drawn as a shaded 3-D box standing on the ground."""

    x: float  # box centre [m], global
    y: float
    heading: float  # [rad], length is along heading
    length: float  # [m]
    width: float  # [m]
    height: float  # [m]
    kind: str  # an object type: vehicle, pedestrian, bicycle, traffic_cone, barrier, czone_sign, generic_object
    color: tuple[int, int, int] = (128, 128, 128)  # RGB


@dataclass(frozen=True)
class TrafficLight:
    """A traffic-light head on a pole, facing the traffic it controls."""

    x: float  # pole foot [m], global
    y: float
    heading: float  # [rad] direction the lamp faces (towards approaching traffic)
    state: str  # one of LIGHT_STATES
    height: float = 4.5  # [m] lamp height


@dataclass(frozen=True)
class RenderWorld:
    """Everything visible around the ego at one instant."""

    surfaces: tuple[Surface, ...] = ()
    markings: tuple[Marking, ...] = ()
    boxes: tuple[Box, ...] = ()
    lights: tuple[TrafficLight, ...] = field(default_factory=tuple)
