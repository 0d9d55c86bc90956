"""Planar frames: angle wrapping and the robot-local frame of section V-B."""

from __future__ import annotations

from typing import Any

import numpy as np

from service.arrays import FloatArray


def wrap_angle(a: FloatArray | float) -> FloatArray:
    """Wrap to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2.0 * np.pi)


def rotate(vx: FloatArray, vy: FloatArray, yaw: FloatArray) -> tuple[FloatArray, FloatArray]:
    """R(yaw) [vx, vy]: body-frame vector into the frame the yaw is measured in."""
    c, s = np.cos(yaw), np.sin(yaw)
    return c * vx - s * vy, s * vx + c * vy


def rotation_and_derivative(yaw: float) -> tuple[FloatArray, FloatArray]:
    """R(yaw) and dR/dyaw (2 x 2 each), for forward-mode Jacobians of planar composition."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]]), np.array([[-s, -c], [c, -s]])


def rotate_sx(yaw: Any, v: Any) -> Any:
    """R(yaw) v for CasADi expressions (yaw a scalar, v a 2-vector); casadi is optional and
    imported only here, by the NLP path."""
    import casadi as ca

    c, s = ca.cos(yaw), ca.sin(yaw)
    return ca.vertcat(c * v[0] - s * v[1], s * v[0] + c * v[1])


def to_local(state: FloatArray, origin: FloatArray) -> FloatArray:
    """Express states (..., >=3) in the frame of ``origin`` = [px, py, yaw] (broadcast).

    Position: R(-yaw0) (p - p0); heading: yaw - yaw0 (not wrapped: the caller unwraps first, so
    a window that turns by more than pi stays continuous); body-frame entries unchanged.
    """
    out = np.array(state, dtype=np.float64, copy=True)
    dx = state[..., 0] - origin[..., 0]
    dy = state[..., 1] - origin[..., 1]
    out[..., 0], out[..., 1] = rotate(dx, dy, -origin[..., 2])
    out[..., 2] = state[..., 2] - origin[..., 2]
    return out


def to_world(state: FloatArray, origin: FloatArray) -> FloatArray:
    """Inverse of :func:`to_local`; the heading is wrapped to (-pi, pi]."""
    out = np.array(state, dtype=np.float64, copy=True)
    x, y = rotate(state[..., 0], state[..., 1], origin[..., 2])
    out[..., 0] = origin[..., 0] + x
    out[..., 1] = origin[..., 1] + y
    out[..., 2] = wrap_angle(state[..., 2] + origin[..., 2])
    return out
