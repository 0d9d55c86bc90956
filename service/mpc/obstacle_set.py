"""A request's obstacles packed into arrays once, for vectorised distance queries (issue 16).

The MPC asks, at every sequential-QP iterate, for the signed distance sd_j(p) and its unit
gradient at the (H + 1) x nc footprint centres, for every obstacle j near them
(:mod:`service.mpc.constraints`). Evaluating :func:`service.geometry.distance_and_gradient`
one obstacle at a time costs a few numpy calls per obstacle; here the shapes are packed by
kind and every query is a handful of array operations whatever the number of obstacles:

* circles: centres (Jc, 2), radii (Jc,): sd = |p - c| - r, g = (p - c) / |p - c|;
* boxes, convex polygons and segments as polygons with V vertices, padded to the largest V by
  repeating the last vertex (a zero-length edge, whose closest point is that vertex, so the
  minimum over edges is unchanged); the distance is to the closest point on the boundary
  edges, negative inside (a segment is the closed polygon a -> b -> a and has no inside).

The same formulas, in the same order of operations, as ``distance_and_gradient``, so the
values agree with it to rounding (tests/service/mpc/test_obstacle_set.py compares both).

Validation and packing happen once per obstacle tuple: :func:`obstacle_set` keeps the last
:data:`CACHE_SIZE` sets by the identity of the tuple (the cache holds the tuple, so its id is
not reused while it is cached), which a session passes unchanged at every step.
"""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np

from service.arrays import FloatArray, IndexArray
from service.geometry import Box, Circle, Obstacle, Polygon, Segment, box_vertices
from service.geometry import validate as validate_obstacle

#: obstacle tuples whose packed (and validated) form is kept
CACHE_SIZE = 256


class ObstacleSet:
    """World-frame obstacles packed by kind (see the module docstring)."""

    def __init__(self, obstacles: tuple[Obstacle, ...]) -> None:
        self.obstacles = obstacles
        n = len(obstacles)
        circles = [(j, o) for j, o in enumerate(obstacles) if isinstance(o, Circle)]
        circ = [j for j, _ in circles]
        poly = [j for j, o in enumerate(obstacles) if not isinstance(o, Circle)]
        #: for each obstacle, its kind (0 circle, 1 polygon) and its row in that kind's arrays
        self.kind = np.zeros(n, dtype=np.int64)
        self.row = np.zeros(n, dtype=np.int64)
        self.kind[poly] = 1
        self.row[circ] = np.arange(len(circ))
        self.row[poly] = np.arange(len(poly))
        self.cc = np.array([o.center for _, o in circles], dtype=np.float64).reshape(-1, 2)
        self.cr = np.array([o.radius for _, o in circles], dtype=np.float64)
        verts = [self._vertices(obstacles[j]) for j in poly]
        vmax = max((v.shape[0] for v in verts), default=0)
        self.pv = np.zeros((len(poly), vmax, 2))
        for r, v in enumerate(verts):
            self.pv[r, : v.shape[0]] = v
            self.pv[r, v.shape[0]:] = v[-1]
        self.pe = np.roll(self.pv, -1, axis=1) - self.pv  # edges v_i -> v_{i+1}
        self.pe2 = np.sum(self.pe * self.pe, axis=2)
        self.pe2_safe = np.where(self.pe2 > 0, self.pe2, 1.0)  # padded edges: t = 0
        self.has_inside = np.array([not isinstance(obstacles[j], Segment) for j in poly],
                                   dtype=bool)
        # bounding circles (centre = vertex mean, radius = farthest vertex)
        self.bc = np.zeros((n, 2))
        self.br = np.zeros(n)
        if circ:
            self.bc[circ], self.br[circ] = self.cc, self.cr
        for j, v in zip(poly, verts, strict=True):
            c = v.mean(axis=0)
            self.bc[j] = c
            self.br[j] = np.max(np.linalg.norm(v - c, axis=1))

    @staticmethod
    def _vertices(o: Obstacle) -> FloatArray:
        if isinstance(o, Box):
            return box_vertices(o)
        if isinstance(o, Polygon):
            return np.array(o.vertices, dtype=np.float64)
        if isinstance(o, Segment):
            return np.array([o.a, o.b], dtype=np.float64)
        raise TypeError(f"not an obstacle: {o!r}")

    def __len__(self) -> int:
        return len(self.obstacles)

    def distance_and_gradient(self, idx: IndexArray, pts: FloatArray
                              ) -> tuple[FloatArray, FloatArray]:
        """sd (P, m) and unit gradients (P, m, 2) of obstacles ``idx`` (m,) at ``pts`` (P, 2)."""
        P, m = pts.shape[0], idx.shape[0]
        sd = np.empty((P, m))
        g = np.empty((P, m, 2))
        is_c = self.kind[idx] == 0
        if np.any(is_c):
            rows = self.row[idx[is_c]]
            d = pts[:, None, :] - self.cc[rows][None]  # (P, mc, 2)
            n = np.sqrt(np.sum(d * d, axis=2))
            sd[:, is_c] = n - self.cr[rows][None]
            g[:, is_c] = np.where(n[..., None] > 1e-12, d / np.maximum(n, 1e-12)[..., None],
                                  [1.0, 0.0])
        is_p = ~is_c
        if np.any(is_p):
            rows = self.row[idx[is_p]]
            a, e = self.pv[rows], self.pe[rows]  # (mp, V, 2)
            ap = pts[:, None, None, :] - a[None]  # (P, mp, V, 2)
            t = np.clip(np.sum(ap * e[None], axis=3) / self.pe2_safe[rows][None], 0.0, 1.0)
            q = a[None] + t[..., None] * e[None]  # closest point on each edge
            d2 = np.sum((pts[:, None, None, :] - q) ** 2, axis=3)  # (P, mp, V)
            k = np.argmin(d2, axis=2)
            qc = np.take_along_axis(q, k[..., None, None], axis=2)[:, :, 0]  # (P, mp, 2)
            cross = e[None, :, :, 0] * ap[..., 1] - e[None, :, :, 1] * ap[..., 0]
            inside = (np.all(cross >= 0, axis=2) | np.all(cross <= 0, axis=2)) \
                & self.has_inside[rows][None]
            d = pts[:, None, :] - qc
            n = np.sqrt(np.sum(d * d, axis=2))
            sign = np.where(inside, -1.0, 1.0)
            sd[:, is_p] = sign * n
            g[:, is_p] = sign[..., None] * np.where(
                n[..., None] > 1e-12, d / np.maximum(n, 1e-12)[..., None], [1.0, 0.0])
        return sd, g


_cache: OrderedDict[int, tuple[tuple[Obstacle, ...], ObstacleSet]] = OrderedDict()
_lock = threading.Lock()


def obstacle_set(obstacles: tuple[Obstacle, ...]) -> ObstacleSet:
    """The validated, packed form of ``obstacles`` (cached by the tuple's identity).

    Raises InvalidInput naming ``obstacles[i].<field>`` for the first bad shape; a tuple that
    failed is not cached, so it fails again."""
    key = id(obstacles)
    with _lock:
        hit = _cache.get(key)
        if hit is not None and hit[0] is obstacles:
            _cache.move_to_end(key)
            return hit[1]
    for i, obs in enumerate(obstacles):
        validate_obstacle(obs, field=f"obstacles[{i}]")
    packed = ObstacleSet(obstacles)
    with _lock:
        _cache[key] = (obstacles, packed)
        _cache.move_to_end(key)
        while len(_cache) > CACHE_SIZE:
            _cache.popitem(last=False)
    return packed


__all__ = ["CACHE_SIZE", "ObstacleSet", "obstacle_set"]
