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
from typing import NamedTuple

import numpy as np

from service.arrays import FloatArray, IndexArray
from service.geometry import Box, Circle, Obstacle, Polygon, Segment, box_vertices
from service.geometry import validate as validate_obstacle

#: obstacle tuples whose packed (and validated) form is kept
CACHE_SIZE = 256
#: obstacle subsets whose gathers one ObstacleSet keeps (ObstacleSet._split)
SPLIT_CACHE_SIZE = 32


class _Circles(NamedTuple):
    cols: IndexArray  # columns of the circles in the queried subset
    cx: FloatArray
    cy: FloatArray
    r: FloatArray


class _Polygons(NamedTuple):
    cols: IndexArray
    vx: FloatArray  # (mp, V) vertices, edges and 1 / |e|^2 (see ObstacleSet.__init__)
    vy: FloatArray
    ex: FloatArray
    ey: FloatArray
    inv_e2: FloatArray
    has_inside: FloatArray  # (mp,) bool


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
        pe = np.roll(self.pv, -1, axis=1) - self.pv  # edges v_i -> v_{i+1}
        self.ex, self.ey = pe[..., 0].copy(), pe[..., 1].copy()  # (Jp, V)
        self.vx, self.vy = self.pv[..., 0].copy(), self.pv[..., 1].copy()
        e2 = self.ex * self.ex + self.ey * self.ey
        # 1 / |e|^2, 0 for the padded zero-length edges (t = 0: their closest point is the vertex)
        self.inv_e2 = np.divide(1.0, e2, out=np.zeros_like(e2), where=e2 > 0)
        # one gather per query: [vx, vy, ex, ey, 1/|e|^2] (Jp, 5, V)
        self.pdata = np.stack([self.vx, self.vy, self.ex, self.ey, self.inv_e2], axis=1)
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
        #: the gathers of :meth:`_split` by obstacle subset (a solve asks 2-4 times for the
        #: same pruned subset, a session's steps mostly for the same few)
        self._splits: dict[bytes, tuple[_Circles | None, _Polygons | None]] = {}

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

    def _split(self, idx: IndexArray) -> tuple[_Circles | None, _Polygons | None]:
        """The circles and polygons among obstacles ``idx``: their columns in ``idx`` and
        their packed data, gathered once per subset (bounded cache; values read-only)."""
        key = idx.tobytes()
        hit = self._splits.get(key)
        if hit is not None:
            return hit
        kind = self.kind[idx]
        circles = polygons = None
        cols = np.flatnonzero(kind == 0)
        if cols.shape[0]:
            rows = self.row[idx[cols]]
            circles = _Circles(cols, self.cc[rows, 0], self.cc[rows, 1], self.cr[rows])
        cols = np.flatnonzero(kind == 1)
        if cols.shape[0]:
            rows = self.row[idx[cols]]
            vx, vy, ex, ey, inv_e2 = np.moveaxis(self.pdata[rows], 1, 0)  # (mp, V) each
            polygons = _Polygons(cols, vx, vy, ex, ey, inv_e2, self.has_inside[rows])
        for part in (circles, polygons):
            for a in () if part is None else part:
                a.flags.writeable = False
        if len(self._splits) >= SPLIT_CACHE_SIZE:
            self._splits.clear()  # a bounded dict; a lost entry is only recomputed
        self._splits[key] = (circles, polygons)
        return circles, polygons

    def distance_and_gradient(self, idx: IndexArray, pts: FloatArray
                              ) -> tuple[FloatArray, FloatArray]:
        """sd (P, m) and unit gradients (P, m, 2) of obstacles ``idx`` (m,) at ``pts`` (P, 2).

        x and y are kept in separate arrays: on these small shapes the cost is the number of
        numpy calls, not the arithmetic."""
        P, m = pts.shape[0], idx.shape[0]
        sd = np.empty((P, m))
        g = np.empty((P, m, 2))
        px, py = pts[:, 0:1], pts[:, 1:2]  # (P, 1)
        circles, polygons = self._split(idx)
        if circles is not None:
            cols = circles.cols
            dx = px - circles.cx  # (P, mc)
            dy = py - circles.cy
            n = np.sqrt(dx * dx + dy * dy)
            sd[:, cols] = n - circles.r
            self._unit(g, cols, dx, dy, n, 1.0)
        if polygons is not None:
            cols, vx, vy, ex, ey, inv_e2 = polygons[:6]
            apx = px[:, :, None] - vx  # (P, mp, V): p - v_i
            apy = py[:, :, None] - vy
            t = np.minimum(np.maximum((apx * ex + apy * ey) * inv_e2, 0.0), 1.0)
            dx = apx - t * ex  # p - closest point of each edge
            dy = apy - t * ey
            d2 = dx * dx + dy * dy
            V = d2.shape[2]
            k = np.argmin(d2, axis=2).reshape(-1) + V * np.arange(P * cols.shape[0])
            dxk = dx.reshape(-1)[k].reshape(P, -1)  # the nearest edge's
            dyk = dy.reshape(-1)[k].reshape(P, -1)
            n = np.sqrt(dxk * dxk + dyk * dyk)
            cross = ex * apy - ey * apx
            inside = ((cross.min(axis=2) >= 0) | (cross.max(axis=2) <= 0)) \
                & polygons.has_inside
            sign = 1.0 - 2.0 * inside
            sd[:, cols] = sign * n
            self._unit(g, cols, dxk, dyk, n, sign)
        return sd, g

    @staticmethod
    def _unit(g: FloatArray, cols: IndexArray, dx: FloatArray, dy: FloatArray, n: FloatArray,
              sign: FloatArray | float) -> None:
        """g[:, cols] = sign (dx, dy) / n, and sign (1, 0) where n ~ 0 (on the boundary)."""
        safe = n > 1e-12
        inv = sign / np.maximum(n, 1e-12)
        g[:, cols, 0] = np.where(safe, dx * inv, sign)
        g[:, cols, 1] = np.where(safe, dy * inv, 0.0)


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
