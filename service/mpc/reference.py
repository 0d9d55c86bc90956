"""Waypoints -> the time-parameterised reference xhat_k of the MPC cost (paper section IV-B).

The waypoints (world frame, e.g. from the A* planner) form a polyline. The robot's position is
projected onto it (closest point, arc length s_0) and the reference moves along the polyline at
the nominal ``speed``: s_k = min(s_0 + speed * k * dt, L). Headings point along the path, chosen
continuous with the robot's current heading (each is the current heading plus a wrapped
difference, then unwrapped along k), so that the quadratic cost on yaw never asks for a 2 pi
turn. A single waypoint becomes the segment from the robot to it.
"""

from __future__ import annotations

import numpy as np

from service.arrays import FloatArray
from service.koopman.frames import wrap_angle


def project_on_polyline(points: FloatArray, p: FloatArray) -> tuple[float, FloatArray]:
    """Arc length of the closest point of the polyline ``points`` (K, 2) to ``p``, and the
    cumulative arc lengths (K,) of the vertices."""
    seg = np.diff(points, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    ok = lengths > 1e-12
    if not np.any(ok):
        return 0.0, cum
    a, d, ln = points[:-1][ok], seg[ok], lengths[ok]
    t = np.clip(np.sum((p - a) * d, axis=1) / ln**2, 0.0, 1.0)
    dist = np.linalg.norm(a + t[:, None] * d - p, axis=1)
    # ties (e.g. at a vertex) go to the later segment so the robot is not sent back
    i = len(dist) - 1 - int(np.argmin(dist[::-1]))
    return float(cum[:-1][ok][i] + t[i] * ln[i]), cum


def build_reference(
    waypoints: FloatArray,
    position: FloatArray,
    yaw: float,
    speed: float,
    dt: float,
    horizon: int,
) -> FloatArray:
    """Reference states (horizon + 1, 6) world [x, y, yaw, vx, vy, wz] for t = k dt, k = 0..H.

    Velocities are the reference's own body-frame velocities (finite differences), used only
    when the request puts a weight on velocities.
    """
    wp = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
    pos = np.asarray(position, dtype=np.float64).reshape(2)
    if wp.shape[0] == 1:
        wp = np.vstack([pos, wp])
    # drop repeated vertices: they carry no heading
    keep = np.concatenate([[True], np.linalg.norm(np.diff(wp, axis=0), axis=1) > 1e-9])
    wp = wp[keep]
    out = np.zeros((horizon + 1, 6))
    if wp.shape[0] == 1:
        out[:, :2] = wp[0]
        out[:, 2] = yaw
        return out
    s0, cum = project_on_polyline(wp, pos)
    total = cum[-1]
    s = np.minimum(s0 + speed * dt * np.arange(horizon + 1), total)
    seg = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, wp.shape[0] - 2)
    d = wp[seg + 1] - wp[seg]
    frac = (s - cum[seg]) / np.maximum(cum[seg + 1] - cum[seg], 1e-12)
    out[:, :2] = wp[seg] + frac[:, None] * d
    heading = np.arctan2(d[:, 1], d[:, 0])
    # continuous with the current heading: yaw + wrap(heading - yaw), then unwrapped along k
    out[:, 2] = yaw + np.unwrap(wrap_angle(heading - yaw))
    # body-frame velocities of the reference itself
    vel = np.diff(out[:, :3], axis=0) / dt
    c, sn = np.cos(out[:-1, 2]), np.sin(out[:-1, 2])
    out[:-1, 3] = c * vel[:, 0] + sn * vel[:, 1]
    out[:-1, 4] = -sn * vel[:, 0] + c * vel[:, 1]
    out[:-1, 5] = vel[:, 2]
    out[-1, 3:] = out[-2, 3:] if horizon > 0 else 0.0
    return out
