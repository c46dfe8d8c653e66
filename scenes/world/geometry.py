"""Plane geometry helpers for the synthetic world: polylines with arc length, offsets, projections, curves."""
from __future__ import annotations

import numpy as np

from scenes.dataclasses import wrap_angle


def headings_of(points: np.ndarray) -> np.ndarray:
    """(K,) tangent heading at each vertex of a (K, 2) polyline (central differences, one-sided at the ends)."""
    p = np.asarray(points, dtype=np.float64)
    d = np.gradient(p, axis=0) if len(p) > 2 else np.repeat(p[-1:] - p[:1], len(p), axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def cumulative_length(points: np.ndarray) -> np.ndarray:
    """(K,) arc length at each vertex, starting at 0 [m]."""
    seg = np.linalg.norm(np.diff(points[:, :2], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample(points: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a (K, 2) polyline at (nearly) uniform arc-length spacing, keeping both end points."""
    s = cumulative_length(points)
    n = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=1)


def offset_polyline(points: np.ndarray, headings: np.ndarray, lateral: float) -> np.ndarray:
    """Shift each vertex by `lateral` metres along heading + 90 deg (positive = left)."""
    normal = np.stack([-np.sin(headings), np.cos(headings)], axis=1)
    return points[:, :2] + lateral * normal


def smoothstep5(u):
    """0 -> 1 with zero slope and curvature at both ends (the lateral profile of a lane change or a lane drop's
    taper); u is clipped to [0, 1], scalar or array."""
    u = min(max(u, 0.0), 1.0) if np.isscalar(u) else np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2)


def hermite_curve(p0, h0: float, p1, h1: float, spacing: float) -> np.ndarray:
    """A cubic Hermite curve from pose (p0, h0) to pose (p1, h1), resampled at `spacing` [m]."""
    p0, p1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    chord = float(np.linalg.norm(p1 - p0))
    turn = abs(float(wrap_angle(h1 - h0)))
    # tangent length that makes a symmetric turn close to a circular arc (4 tan(turn / 4) r, r from the chord)
    scale = chord if turn < 1e-3 else chord * 2.0 * np.tan(turn / 4.0) / np.sin(turn / 2.0)
    t0 = scale * np.array([np.cos(h0), np.sin(h0)])
    t1 = scale * np.array([np.cos(h1), np.sin(h1)])
    u = np.linspace(0.0, 1.0, 400)[:, None]
    h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
    dense = h00 * p0 + h10 * t0 + h01 * p1 + h11 * t1
    return resample(dense, spacing)


def arc_points(center, radius: float, start_angle: float, sweep: float, spacing: float) -> np.ndarray:
    """Points on a circular arc from `start_angle`, sweeping `sweep` rad (positive = counter-clockwise)."""
    n = max(2, int(np.ceil(abs(sweep) * radius / spacing)) + 1)
    a = start_angle + np.linspace(0.0, sweep, n)
    return np.asarray(center, dtype=np.float64) + radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def ring(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Polygon ring (not repeated) bounded by a left and a right boundary running the same way."""
    return np.concatenate([left, right[::-1]], axis=0)


class Polyline:
    """A 2-D path with arc-length parameterisation: (x, y, heading) samples, interpolation and projection."""

    def __init__(self, points: np.ndarray, headings: np.ndarray | None = None):
        pts = np.asarray(points, dtype=np.float64)[:, :2]
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
        pts = pts[keep]
        if len(pts) < 2:
            raise ValueError(f"a polyline needs at least 2 distinct points, got {len(pts)}")
        self.points = pts  # (K, 2) [m]
        hd = headings_of(pts) if headings is None else np.asarray(headings, dtype=np.float64)[keep]
        self.headings = np.unwrap(hd)  # (K,) [rad] unwrapped
        self.s = cumulative_length(pts)  # (K,) [m]
        self.length = float(self.s[-1])
        ds = np.maximum(np.gradient(self.s), 1e-6)
        self.curvature = np.gradient(self.headings) / ds  # (K,) [1/m]
        seg = np.diff(pts, axis=0)
        self._seg_len = np.linalg.norm(seg, axis=1)  # (K-1,)
        self._seg_u = seg / self._seg_len[:, None]  # (K-1, 2) unit directions

    def interpolate(self, s) -> np.ndarray:
        """(..., 3) x, y, heading (wrapped) at arc length s, clipped to the path."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        x = np.interp(s, self.s, self.points[:, 0])
        y = np.interp(s, self.s, self.points[:, 1])
        h = np.interp(s, self.s, self.headings)
        if np.ndim(s) == 0:
            return np.array([x, y, float(wrap_angle(h))])
        return np.stack([x, y, wrap_angle(h)], axis=-1)

    def curvature_at(self, s) -> np.ndarray:
        return np.interp(np.clip(s, 0.0, self.length), self.s, self.curvature)

    def project(self, xy, s_min: float = -np.inf, s_max: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and signed distance (left positive) of points (N, 2) to the part of the path in
        [s_min, s_max] (clipped to the window, so s == the window bound means "outside it"); points beyond the
        path's own ends project onto the end segments' extensions."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        last = len(self.s) - 1
        i0 = max(0, int(np.searchsorted(self.s, s_min, side="right")) - 1)
        i1 = min(last, int(np.searchsorted(self.s, s_max, side="left")))
        i1 = max(i1, i0 + 1)
        a = self.points[i0:i1]  # (S, 2) segment starts
        u = self._seg_u[i0:i1]
        seg_len = self._seg_len[i0:i1]
        rx = xy[:, 0, None] - a[None, :, 0]  # (N, S)
        ry = xy[:, 1, None] - a[None, :, 1]
        t = rx * u[None, :, 0] + ry * u[None, :, 1]
        lo = np.zeros_like(seg_len)
        hi = seg_len.copy()
        if i0 == 0:
            lo[0] = -np.inf
        if i1 == last:
            hi[-1] = np.inf
        tc = np.clip(t, lo, hi)
        ex = rx - tc * u[None, :, 0]
        ey = ry - tc * u[None, :, 1]
        d2 = ex * ex + ey * ey
        j = np.argmin(d2, axis=1)
        n = np.arange(len(xy))
        s = self.s[i0 + j] + tc[n, j]
        cross = u[j, 0] * ry[n, j] - u[j, 1] * rx[n, j]
        return s, np.where(cross >= 0, 1.0, -1.0) * np.sqrt(d2[n, j])
