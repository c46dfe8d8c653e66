"""Run one episode at 10 Hz and keep what the log needs: ego poses every step, boxes and lights every 5th step.

The ego's body-frame velocity and acceleration come from its own motion state (speed, applied acceleration,
curvature of the driven path); the 10 Hz poses integrate exactly that motion, so they are consistent.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely.geometry import Polygon

from scenes.dataclasses import wrap_angle
from scenes.world.actors import TokenSource, lane_vehicle
from scenes.world.route import footprint
from scenes.world.scenarios import EpisodeSetup, _conflicts
from scenes.world.traffic import DT_S, Actor, TrafficSim

STEPS_PER_FRAME = 5  # 10 Hz simulation, 2 Hz log
ANNOTATION_RADIUS_M = 100.0  # [m] boxes farther from the ego are not annotated


@dataclass(frozen=True)
class BoxState:
    token: str
    kind: str
    x: float  # box centre, global [m]
    y: float
    heading: float  # [rad]
    length: float
    width: float
    height: float
    vx: float  # global [m/s]
    vy: float
    color: tuple


@dataclass
class EpisodeRecord:
    setup: EpisodeSetup
    poses: np.ndarray  # (K, 3) ego rear-axle poses every step, global, heading unwrapped
    frame_steps: np.ndarray  # (F,) step index of each log frame
    frame_boxes: list[list[BoxState]]  # per frame: every box within ANNOTATION_RADIUS_M (ego excluded)
    frame_lights: list[dict[str, str]]  # per frame: connector id -> light state
    dynamics: np.ndarray  # (F, 4) vx, vy, ax, ay in the body frame
    yaw_rate: np.ndarray  # (F,) [rad/s]
    collisions: int  # frames where the ego footprint overlaps a box (should be 0)

    @property
    def frame_poses(self) -> np.ndarray:
        p = self.poses[self.frame_steps].copy()
        p[:, 2] = wrap_angle(p[:, 2])
        return p


def _box(a: Actor) -> BoxState:
    return BoxState(a.token, a.kind, float(a.x), float(a.y), float(wrap_angle(a.heading)), float(a.length),
                    float(a.width), float(a.height), float(a.vx), float(a.vy), tuple(a.color))


def _box_polygon(b: BoxState) -> Polygon:
    c, s = np.cos(b.heading), np.sin(b.heading)
    hl, hw = b.length / 2, b.width / 2
    return Polygon([(b.x + c * u - s * v, b.y + s * u + c * v) for u, v in ((hl, hw), (-hl, hw), (-hl, -hw),
                                                                            (hl, -hw))])


def run_episode(setup: EpisodeSetup, num_frames: int, warmup_steps: int, rng: np.random.Generator,
                token_key, inflow_per_s: float = 0.08) -> EpisodeRecord:
    """Simulate `warmup_steps` + the log + one extra step (for the differences at the last frame)."""
    sim = TrafficSim(setup.layout.map, setup.signals, setup.actors)
    ego = setup.ego
    frame_steps = warmup_steps + STEPS_PER_FRAME * np.arange(num_frames)
    total = int(frame_steps[-1]) + 2
    poses = np.zeros((total, 3))
    motion = np.zeros((total, 3))  # speed [m/s], longitudinal acceleration [m/s^2], path curvature [1/m]
    frame_boxes, frame_lights = [], []
    collisions = 0
    tokens = TokenSource(("inflow", token_key))
    next_frame = 0
    for k in range(total):
        t = k * DT_S
        lights = setup.signals.states(t)
        ego_actor = ego.as_actor()
        snap, boxes = sim.decide(t, lights, ego_actor)
        ego.decide(t, snap, len(boxes) - 1, lights)
        poses[k] = ego.pose()
        motion[k] = ego.v, ego.a, ego.curvature()
        if next_frame < num_frames and k == frame_steps[next_frame]:
            ex, ey = ego_actor.x, ego_actor.y
            near = [_box(a) for a in boxes[:-1] if (a.x - ex) ** 2 + (a.y - ey) ** 2 <= ANNOTATION_RADIUS_M ** 2]
            fp = footprint(poses[k], ego.params)
            collisions += any(_box_polygon(b).intersects(fp) for b in near
                              if (b.x - ex) ** 2 + (b.y - ey) ** 2 < 15.0 ** 2)
            frame_boxes.append(near)
            frame_lights.append(lights)
            next_frame += 1
        sim.advance(t)
        ego.step(t)
        _inflow(sim, setup, rng, tokens, inflow_per_s, ego_actor)
    poses[:, 2] = np.unwrap(poses[:, 2])
    dyn, yaw_rate = body_dynamics(motion, frame_steps)
    return EpisodeRecord(setup, poses, frame_steps, frame_boxes, frame_lights, dyn, yaw_rate, int(collisions))


def body_dynamics(motion: np.ndarray, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, 4) body-frame vx, vy, ax, ay and (F,) yaw rate at the given steps.

    The rear axle of a car following a path does not slip sideways (vy = 0); ax is the applied longitudinal
    acceleration (speed changes by exactly ax * dt per step) and ay = v^2 * curvature of the driven path."""
    v, a, kappa = motion[steps, 0], motion[steps, 1], motion[steps, 2]
    dyn = np.stack([v, np.zeros_like(v), a, v * v * kappa], axis=1)
    return dyn, v * kappa


def _inflow(sim: TrafficSim, setup: EpisodeSetup, rng, tokens, rate: float, ego: Actor) -> None:
    """New vehicles enter at the map's entry lanes (Poisson), when the entry is free."""
    for lane_id in setup.entry_lanes:
        if rng.random() >= rate * DT_S:
            continue
        veh = lane_vehicle(setup.layout.map, rng, tokens, lane_id, 3.0)
        if not _conflicts(veh, sim.active() + [ego], lon_gap=15.0):
            sim.actors.append(veh)
