"""Observation interpolation from 2 Hz frames to 10 Hz steps (navsim-reference.md 6)."""
from __future__ import annotations

import numpy as np

from scenes.dataclasses import Annotations, Cameras, EgoStatus, Frame, wrap_angle
from scenes.world.observation import build_observation


def _frame(k: int, ego_pose, boxes: dict) -> Frame:
    """Frame k (t = 0.5 k s) with boxes {token: (kind, gx, gy, gheading, vx, vy)} given globally."""
    x0, y0, h0 = ego_pose
    c, s = np.cos(h0), np.sin(h0)
    rows, names, vel, toks = [], [], [], []
    for tok, (kind, gx, gy, gh, vx, vy) in boxes.items():
        dx, dy = gx - x0, gy - y0
        rows.append([c * dx + s * dy, -s * dx + c * dy, 0.8, 4.5, 1.9, 1.6, gh - h0])
        vel.append([c * vx + s * vy, -s * vx + c * vy, 0.0])
        names.append(kind)
        toks.append(tok)
    ann = Annotations(np.array(rows).reshape(-1, 7), tuple(names), np.array(vel).reshape(-1, 3), tuple(toks),
                      tuple(toks))
    status = EgoStatus(np.array(ego_pose, dtype=float), np.zeros(2), np.zeros(2), np.array([0, 1, 0, 0]), True)
    return Frame(f"{k:016x}", 1_000_000 + 500_000 * k, ("1",), (), ann, status, Cameras({}))


def _ego(k):  # the ego itself drives and turns, so the frame conversion is exercised
    return (10.0 + 4.0 * k, -3.0 + 0.5 * k, 0.3 + 0.05 * k)


def test_linear_motion_is_exact_at_10hz():
    v = np.array([3.0, -1.0])
    frames = []
    for k in range(11):
        p = np.array([100.0, 50.0]) + v * 0.5 * k
        frames.append(_frame(k, _ego(k), {"car": ("vehicle", p[0], p[1], 0.2 + 0.01 * k, v[0], v[1])}))
    obs = build_observation(frames)
    assert obs.num_steps == 51 and obs.tokens == ("car",)
    t = 0.1 * np.arange(51)
    assert obs.present.all()
    assert np.allclose(obs.x[:, 0], 100.0 + v[0] * t, atol=1e-9)
    assert np.allclose(obs.y[:, 0], 50.0 + v[1] * t, atol=1e-9)
    assert np.allclose(obs.heading[:, 0], 0.2 + 0.02 * t, atol=1e-9)
    assert np.allclose(obs.vx[:, 0], v[0]) and np.allclose(obs.vy[:, 0], v[1])
    assert np.allclose([obs.length[0], obs.width[0], obs.height[0]], [4.5, 1.9, 1.6])


def test_heading_interpolates_across_pi():
    frames = [_frame(k, _ego(k), {"car": ("vehicle", 0.0, 0.0, wrap_angle(np.pi - 0.1 + 0.04 * k), 0, 0)})
              for k in range(11)]
    obs = build_observation(frames)
    expected = wrap_angle(np.pi - 0.1 + 0.08 * 0.1 * np.arange(51))
    assert np.allclose(wrap_angle(obs.heading[:, 0] - expected), 0.0, atol=1e-9)


def test_single_sighting_is_constant_everywhere():
    frames = [_frame(k, _ego(k), {"cone": ("traffic_cone", 7.0, 8.0, 0.5, 0, 0)} if k == 4 else {})
              for k in range(11)]
    obs = build_observation(frames)
    assert obs.present[:, 0].all()
    assert np.allclose(obs.x[:, 0], 7.0) and np.allclose(obs.y[:, 0], 8.0) and np.allclose(obs.heading[:, 0], 0.5)
    assert np.all(obs.vx[:, 0] == 0) and np.all(obs.vy[:, 0] == 0)


def test_absent_outside_observed_span():
    frames = [_frame(k, _ego(k), {"ped": ("pedestrian", 1.0 * k, 2.0, 0.0, 2.0, 0.0)} if 2 <= k <= 6 else {})
              for k in range(11)]
    obs = build_observation(frames)
    present = obs.present[:, 0]
    assert not present[:10].any() and present[10:31].all() and not present[31:].any()
    assert np.all(np.isnan(obs.x[~present, 0]))
    assert np.allclose(obs.x[10:31, 0], 0.2 * np.arange(10, 31), atol=1e-9)  # x = 2 t


def test_static_objects_have_no_velocity_and_first_dims_win():
    frames = []
    for k in range(11):
        f = _frame(k, _ego(k), {"cone": ("traffic_cone", 3.0, 3.0, 0.0, 5.0, 5.0)})
        if k == 3:  # later sightings with other dimensions do not change the box
            b = f.annotations.boxes.copy()
            b[:, 3:6] = [9.0, 9.0, 9.0]
            f = Frame(f.token, f.timestamp, f.roadblock_ids, f.traffic_lights,
                      Annotations(b, f.annotations.names, f.annotations.velocity_3d, f.annotations.instance_tokens,
                                  f.annotations.track_tokens), f.ego_status, f.cameras)
        frames.append(f)
    obs = build_observation(frames)
    assert np.all(obs.vx == 0) and np.all(obs.vy == 0)
    assert obs.length[0] == 4.5 and obs.types == ("traffic_cone",)
