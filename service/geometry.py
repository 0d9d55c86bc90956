"""Planar obstacles and their signed distance (shared by the MPC and the A* planner).

Shapes (world frame): circles, boxes with a yaw, convex polygons and line segments. For a point
p, ``signed_distance`` is the Euclidean distance to the shape's boundary, negative inside
(segments have no inside). ``gradient`` is the unit vector along which the distance grows
fastest, (p - closest boundary point) / |.|, flipped inside. For a convex shape the half-plane

    sd(p_bar) + g(p_bar) . (p - p_bar) >= r

is a conservative linearisation of sd(p) >= r around p_bar (the shape lies on the far side of
the tangent line), which is what the MPC's distance constraints use (paper section IV-B).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from service.arrays import BoolArray, FloatArray
from service.errors import InvalidInput

#: largest magnitude (m) of any obstacle coordinate or size, map bound or position. A shape
#: of size 1e308 overflows the squared distances (inf - inf = nan), and a nan distance is a
#: constraint nobody enforces; 1e6 m (1000 km) keeps every square and sum far from overflow
#: and still leaves 1e-10 m of float resolution.
MAX_COORDINATE: float = 1e6


@dataclass(frozen=True)
class Circle:
    center: tuple[float, float]
    radius: float


@dataclass(frozen=True)
class Box:
    center: tuple[float, float]
    size: tuple[float, float]  # full width (along the box's x) and height
    yaw: float = 0.0


@dataclass(frozen=True)
class Polygon:
    vertices: tuple[tuple[float, float], ...]  # convex, either orientation


@dataclass(frozen=True)
class Segment:
    a: tuple[float, float]
    b: tuple[float, float]


Obstacle = Circle | Box | Polygon | Segment


def validate(obs: Obstacle, field: str = "obstacles") -> None:
    """Refuse degenerate or non-finite shapes with a message naming ``field``."""
    for part, numbers in _parts(obs):
        # plain floats, not numpy: a handful of numbers per shape (issue 16's profile)
        try:
            vals = [float(v) for v in numbers]
        except (TypeError, ValueError):
            raise InvalidInput("obstacle coordinates must be numbers",
                               field=f"{field}.{part}") from None
        if not all(math.isfinite(v) for v in vals):
            raise InvalidInput("obstacle coordinates must be finite", field=f"{field}.{part}")
        if any(abs(v) > MAX_COORDINATE for v in vals):
            # refused, never dropped: a shape too large to compute with must not be ignored
            raise InvalidInput(f"obstacle {part} must be within +-{MAX_COORDINATE:g} m",
                               field=f"{field}.{part}")
    if isinstance(obs, Circle) and not obs.radius > 0:
        raise InvalidInput("circle radius must be > 0", field=f"{field}.radius")
    if isinstance(obs, Box) and not (obs.size[0] > 0 and obs.size[1] > 0):
        raise InvalidInput("box size must be > 0", field=f"{field}.size")
    if isinstance(obs, Polygon):
        v = np.asarray(obs.vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[0] < 3 or v.shape[1] != 2:
            raise InvalidInput("a polygon needs at least 3 [x, y] vertices",
                               field=f"{field}.vertices")
        e = np.roll(v, -1, axis=0) - v
        cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
        if not (np.all(cross >= -1e-12) or np.all(cross <= 1e-12)) or np.all(np.abs(cross) < 1e-12):
            raise InvalidInput("polygon must be convex and non-degenerate",
                               field=f"{field}.vertices")
    if isinstance(obs, Segment) and np.allclose(obs.a, obs.b):
        raise InvalidInput("segment end points must differ", field=f"{field}.b")


def _parts(obs: Obstacle) -> list[tuple[str, list[float]]]:
    """The shape's numbers by field name (for error messages that name the field)."""
    if isinstance(obs, Circle):
        return [("center", [*obs.center]), ("radius", [obs.radius])]
    if isinstance(obs, Box):
        return [("center", [*obs.center]), ("size", [*obs.size]), ("yaw", [obs.yaw])]
    if isinstance(obs, Polygon):
        return [("vertices", [c for v in obs.vertices for c in v])]
    return [("a", [*obs.a]), ("b", [*obs.b])]


def vertex_count(obs: Obstacle) -> int:
    """Vertices of a shape as the cost caps count them (circle 1, segment 2, box 4)."""
    if isinstance(obs, Circle):
        return 1
    if isinstance(obs, Segment):
        return 2
    if isinstance(obs, Box):
        return 4
    return len(obs.vertices)


def box_vertices(box: Box) -> FloatArray:
    hw, hh = box.size[0] / 2.0, box.size[1] / 2.0
    local = np.array([[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh]])
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    corners: FloatArray = local @ np.array([[c, s], [-s, c]]) + np.asarray(box.center)
    return corners


def _closest_on_segments(p: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """Closest points to p (N, 2) over segments a->b (M, 2): returns (N, 2)."""
    ab = b - a  # (M, 2)
    ap = p[:, None, :] - a[None, :, :]  # (N, M, 2)
    t = np.clip(np.sum(ap * ab, axis=2) / np.sum(ab * ab, axis=1), 0.0, 1.0)
    q = a[None] + t[..., None] * ab[None]  # (N, M, 2)
    d2 = np.sum((p[:, None, :] - q) ** 2, axis=2)
    k = np.argmin(d2, axis=1)
    closest: FloatArray = q[np.arange(p.shape[0]), k]
    return closest


def _inside_convex(p: FloatArray, v: FloatArray) -> BoolArray:
    e = np.roll(v, -1, axis=0) - v
    rel = p[:, None, :] - v[None]
    cross = e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]
    inside: BoolArray = np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)
    return inside


def distance_and_gradient(obs: Obstacle, points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Signed distance (N,) and its unit gradient (N, 2) at ``points`` (N, 2)."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    if isinstance(obs, Circle):
        d = p - np.asarray(obs.center)
        n = np.linalg.norm(d, axis=1)
        g = np.where(n[:, None] > 1e-12, d / np.maximum(n, 1e-12)[:, None], [1.0, 0.0])
        return n - obs.radius, g
    if isinstance(obs, Segment):
        a, b = np.asarray([obs.a]), np.asarray([obs.b])
        q = _closest_on_segments(p, a, b)
        inside = np.zeros(p.shape[0], dtype=bool)
    else:
        v = box_vertices(obs) if isinstance(obs, Box) else np.asarray(obs.vertices, float)
        q = _closest_on_segments(p, v, np.roll(v, -1, axis=0))
        inside = _inside_convex(p, v)
    d = p - q
    n = np.linalg.norm(d, axis=1)
    sign = np.where(inside, -1.0, 1.0)
    g = np.where(n[:, None] > 1e-12, d / np.maximum(n, 1e-12)[:, None], [1.0, 0.0])
    return sign * n, sign[:, None] * g


def signed_distance(obs: Obstacle, points: FloatArray) -> FloatArray:
    """Signed distance from ``points`` (N, 2) to ``obs`` (negative inside)."""
    return distance_and_gradient(obs, points)[0]


def min_signed_distance(obstacles: Sequence[Obstacle], points: FloatArray) -> FloatArray:
    """Distance from each point to the nearest obstacle (+inf when there are none)."""
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    out = np.full(p.shape[0], np.inf)
    for obs in obstacles:
        out = np.minimum(out, signed_distance(obs, p))
    return out
