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


def _segments(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Edge vectors (K-1, 2) and lengths (K-1,) of the polyline ``points`` (K, 2).

    The length as sqrt(dx dx + dy dy): the arithmetic ``np.linalg.norm(axis=1)`` does on 2
    components, in two numpy calls fewer (the reference is built at every MPC call)."""
    seg = points[1:] - points[:-1]
    dx, dy = seg[:, 0], seg[:, 1]
    return seg, np.sqrt(dx * dx + dy * dy)


def _project(points: FloatArray, seg: FloatArray, lengths: FloatArray, p: FloatArray
             ) -> tuple[float, FloatArray]:
    """:func:`project_on_polyline` with the edges already computed."""
    cum = np.zeros(lengths.shape[0] + 1)
    np.cumsum(lengths, out=cum[1:])
    ok = lengths > 1e-12
    if not ok.any():
        return 0.0, cum
    if not ok.all():
        points, seg, lengths, starts = points[:-1][ok], seg[ok], lengths[ok], cum[:-1][ok]
    else:
        points, starts = points[:-1], cum[:-1]
    ax, ay = p[0] - points[:, 0], p[1] - points[:, 1]  # p - a
    dx, dy = seg[:, 0], seg[:, 1]
    t = np.minimum(np.maximum((ax * dx + ay * dy) / lengths**2, 0.0), 1.0)  # clip
    ex, ey = t * dx - ax, t * dy - ay  # a + t d - p
    dist = np.sqrt(ex * ex + ey * ey)
    # ties (e.g. at a vertex) go to the later segment so the robot is not sent back
    i = len(dist) - 1 - int(np.argmin(dist[::-1]))
    return float(starts[i] + t[i] * lengths[i]), cum


def project_on_polyline(points: FloatArray, p: FloatArray) -> tuple[float, FloatArray]:
    """Arc length of the closest point of the polyline ``points`` (K, 2) to ``p``, and the
    cumulative arc lengths (K,) of the vertices."""
    seg, lengths = _segments(points)
    return _project(points, seg, lengths, np.asarray(p, dtype=np.float64))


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
    seg, lengths = _segments(wp)
    # drop repeated vertices: they carry no heading
    keep = lengths > 1e-9
    if not keep.all():
        wp = wp[np.concatenate([[True], keep])]
        seg, lengths = _segments(wp)
    out = np.zeros((horizon + 1, 6))
    if wp.shape[0] == 1:
        out[:, :2] = wp[0]
        out[:, 2] = yaw
        return out
    s0, cum = _project(wp, seg, lengths, pos)
    s = np.minimum(s0 + speed * dt * np.arange(horizon + 1), cum[-1])
    k = np.minimum(np.maximum(np.searchsorted(cum, s, side="right") - 1, 0), wp.shape[0] - 2)
    d = seg[k]
    frac = (s - cum[k]) / np.maximum(lengths[k], 1e-12)
    out[:, :2] = wp[k] + frac[:, None] * d
    # one heading per edge, looked up per step (the same arctan2 of the same numbers)
    heading = np.arctan2(seg[:, 1], seg[:, 0])[k]
    # continuous with the current heading: yaw + wrap(heading - yaw), then unwrapped along k
    rel = wrap_angle(heading - yaw)
    if rel.shape[0] > 1 and np.abs(rel[1:] - rel[:-1]).max() >= np.pi:
        rel = np.unwrap(rel)  # else unwrap changes nothing: no step reaches pi
    out[:, 2] = yaw + rel
    # body-frame velocities of the reference itself
    vel = (out[1:, :3] - out[:-1, :3]) / dt
    c, sn = np.cos(out[:-1, 2]), np.sin(out[:-1, 2])
    out[:-1, 3] = c * vel[:, 0] + sn * vel[:, 1]
    out[:-1, 4] = -sn * vel[:, 0] + c * vel[:, 1]
    out[:-1, 5] = vel[:, 2]
    out[-1, 3:] = out[-2, 3:] if horizon > 0 else 0.0
    return out
