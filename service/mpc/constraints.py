"""Obstacle distance constraints of the MPC, linearised into half-planes (paper section IV-B).

For footprint circle i (centre offset o_i in the robot frame, radius r_i), step k and obstacle
j, the centre is c_{k,i} = p_k + R(yaw_k) o_i and the barrier is

    h_{k,i,j} = sd_j(c_{k,i}) - r_i - margin,

sd_j being :func:`service.geometry.distance_and_gradient`. The paper's constraint is h >= 0 at
every step k = 1..H, or the discrete-time CBF h_{k} >= gamma h_{k-1} (gamma in [0, 1); h_0 is
the current state's, a constant; gamma = 0 is the plain constraint). sd is non-convex in the
commands, so around the predicted trajectory U_bar of the previous iterate

    h(U) ~ h_bar + g^T (dc/dU) (U - U_bar),     g = grad sd at c_bar,

which for a convex obstacle is the tangent half-plane of the inflated shape: feasible for the
linearisation implies feasible for the obstacle (up to the change of c through the heading).

Pruning, for speed: an obstacle's bounding circle gives the lower bound |c - centre| - R <= sd
for all centres in one vectorised operation; only obstacles whose bound comes within
``prune_distance`` of some centre are evaluated exactly, and only (k, i, j) with
h_bar < prune_distance become rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from service.arrays import BoolArray, FloatArray, IndexArray
from service.geometry import Box, Circle, Obstacle, Polygon, Segment, box_vertices
from service.geometry import distance_and_gradient as sd_grad
from service.mpc.problem import FootprintCircle


def _to_local_points(pts: FloatArray, origin: FloatArray) -> FloatArray:
    c, s = np.cos(origin[2]), np.sin(origin[2])
    d = np.atleast_2d(pts) - origin[:2]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def obstacle_to_local(obs: Obstacle, origin: FloatArray) -> Obstacle:
    """Express a world-frame obstacle in the frame of ``origin`` = [px, py, yaw] (a rigid
    motion: signed distances are unchanged)."""
    if isinstance(obs, Circle):
        return Circle(tuple(_to_local_points(np.array(obs.center), origin)[0]), obs.radius)
    if isinstance(obs, Box):
        return Box(tuple(_to_local_points(np.array(obs.center), origin)[0]), obs.size,
                   obs.yaw - float(origin[2]))
    if isinstance(obs, Polygon):
        v = _to_local_points(np.array(obs.vertices, dtype=np.float64), origin)
        return Polygon(tuple(map(tuple, v)))
    if isinstance(obs, Segment):
        ab = _to_local_points(np.array([obs.a, obs.b], dtype=np.float64), origin)
        return Segment(tuple(ab[0]), tuple(ab[1]))
    raise TypeError(f"not an obstacle: {obs!r}")


def bounding_circles(obstacles: tuple[Obstacle, ...]) -> tuple[FloatArray, FloatArray]:
    """Centres (J, 2) and radii (J,) of circles containing each obstacle."""
    cen = np.zeros((len(obstacles), 2))
    rad = np.zeros(len(obstacles))
    for j, o in enumerate(obstacles):
        if isinstance(o, Circle):
            cen[j], rad[j] = o.center, o.radius
            continue
        v = (box_vertices(o) if isinstance(o, Box) else
             np.array(o.vertices, float) if isinstance(o, Polygon) else
             np.array([o.a, o.b], float))
        cen[j] = v.mean(axis=0)
        rad[j] = np.max(np.linalg.norm(v - cen[j], axis=1))
    return cen, rad


def footprint_centres(X: FloatArray, footprint: tuple[FootprintCircle, ...]) -> FloatArray:
    """Centres (H + 1, nc, 2) of the footprint circles at the current pose (the local origin)
    and at the predicted local states X (H, >=3)."""
    poses = np.vstack([np.zeros(3), X[:, :3]])
    off = np.array([f.offset for f in footprint], dtype=np.float64)  # (nc, 2)
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    rx = c * off[None, :, 0] - s * off[None, :, 1]
    ry = s * off[None, :, 0] + c * off[None, :, 1]
    centres: FloatArray = poses[:, None, :2] + np.stack([rx, ry], axis=-1)
    return centres


def centre_jacobian(X: FloatArray, J: FloatArray, footprint: tuple[FootprintCircle, ...]
                    ) -> FloatArray:
    """d c_{k,i} / dU (H + 1, nc, 2, 3H): dp_k + dR(yaw_k) o_i dyaw_k (zero at k = 0)."""
    H, _, N = J.shape
    off = np.array([f.offset for f in footprint], dtype=np.float64)
    c, s = np.cos(X[:, 2])[:, None], np.sin(X[:, 2])[:, None]
    # dR/dyaw o = [-s ox - c oy, c ox - s oy]
    drx = -s * off[None, :, 0] - c * off[None, :, 1]
    dry = c * off[None, :, 0] - s * off[None, :, 1]
    dro = np.stack([drx, dry], axis=-1)  # (H, nc, 2)
    out = np.zeros((H + 1, off.shape[0], 2, N))
    out[1:] = J[:, None, :2, :] + dro[..., None] * J[:, None, None, 2, :]
    return out


@dataclass
class Near:
    """Exact distances from the footprint centres to the obstacles near them."""

    idx: IndexArray  # (m,) indices into the (local) obstacle tuple
    sd: FloatArray  # (H + 1, nc, m)
    g: FloatArray  # (H + 1, nc, m, 2)
    h: FloatArray  # (H + 1, nc, m) barrier sd - r_i - margin

    @property
    def empty(self) -> bool:
        return bool(self.idx.shape[0] == 0)


class ObstacleField:
    """The request's obstacles (world frame) seen from the robot-local frame of ``origin``.

    The obstacles stay in the world frame: transforming the few query points (and gradients)
    is cheaper than transforming every obstacle object. Everything this class returns is in
    the local frame.
    """

    def __init__(self, obstacles: tuple[Obstacle, ...], footprint: tuple[FootprintCircle, ...],
                 margin: float, prune_distance: float, gamma: float,
                 origin: FloatArray | None = None) -> None:
        self.world = obstacles
        self.origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
        c, s = np.cos(self.origin[2]), np.sin(self.origin[2])
        self._R = np.array([[c, -s], [s, c]])  # local -> world rotation
        self._local: dict[int, Obstacle] = {}
        self.radii = np.array([f.radius for f in footprint], dtype=np.float64)
        self.footprint = footprint
        self.margin = float(margin)
        self.prune = float(prune_distance)
        self.gamma = float(gamma)
        bc, self.br = bounding_circles(obstacles)
        self.bc = (bc - self.origin[:2]) @ self._R  # centres in the local frame

    @property
    def obstacles(self) -> tuple[Obstacle, ...]:
        return self.world

    def local(self, j: int) -> Obstacle:
        """Obstacle j in the local frame (built on demand, e.g. for the NLP's circles)."""
        if j not in self._local:
            self._local[j] = obstacle_to_local(self.world[j], self.origin)
        return self._local[j]

    def _sd(self, j: int, pts: FloatArray) -> tuple[FloatArray, FloatArray]:
        """sd and local-frame gradient of world obstacle j at local points."""
        d, g = sd_grad(self.world[j], pts @ self._R.T + self.origin[:2])
        return d, g @ self._R

    def lower_bounds(self, centres: FloatArray) -> FloatArray:
        """Lower bound (J,) of min over centres of sd_j - r_i - margin."""
        if not self.obstacles:
            return np.zeros(0)
        pts = centres.reshape(-1, 2)
        d = np.linalg.norm(pts[:, None, :] - self.bc[None], axis=2) - self.br[None]
        lb: FloatArray = d.min(axis=0) - self.radii.max() - self.margin
        return lb

    def near(self, centres: FloatArray, within: float | None = None) -> Near:
        """Exact sd and gradients for the obstacles whose bound is below ``within``."""
        within = self.prune if within is None else within
        H1, nc, _ = centres.shape
        idx = np.flatnonzero(self.lower_bounds(centres) < within)
        sd = np.zeros((H1, nc, idx.shape[0]))
        g = np.zeros((H1, nc, idx.shape[0], 2))
        pts = centres.reshape(-1, 2)
        for col, j in enumerate(idx):
            d, gr = self._sd(int(j), pts)
            sd[:, :, col] = d.reshape(H1, nc)
            g[:, :, col] = gr.reshape(H1, nc, 2)
        h = sd - self.radii[None, :, None] - self.margin
        return Near(idx, sd, g, h)

    def active(self, near: Near) -> BoolArray:
        """Mask (H, nc, m) of the (k = 1..H, i, j) that get a constraint row."""
        act = near.h[1:] < self.prune
        if self.gamma > 0:
            act |= near.h[:-1] < self.prune
        return act

    def violation(self, near: Near) -> float:
        """Largest violation of the imposed constraints (h_k >= gamma h_{k-1}) at ``near``."""
        if near.empty:
            return 0.0
        v = self.gamma * near.h[:-1] - near.h[1:]
        act = self.active(near)
        return float(max(0.0, np.max(np.where(act, v, -np.inf)))) if np.any(act) else 0.0

    def rows(self, near: Near, Jc: FloatArray, U_bar: FloatArray
             ) -> tuple[FloatArray, FloatArray]:
        """Linearised constraints G U >= b (one row per active (k, i, j))."""
        N = Jc.shape[-1]
        if near.empty:
            return np.zeros((0, N)), np.zeros(0)
        a = np.einsum("kimd,kidn->kimn", near.g, Jc)  # dh/dU (H+1, nc, m, 3H)
        const = near.h - a @ U_bar  # h ~ const + a U
        coef = a[1:] - self.gamma * a[:-1]
        rhs = -const[1:] + self.gamma * const[:-1]
        act = self.active(near)
        return coef[act], rhs[act]

    def min_clearance(self, centres: FloatArray) -> float:
        """Exact min over steps 1..H, circles and *all* obstacles of sd - r_i (branch and
        bound on the bounding-circle lower bounds)."""
        if not self.obstacles:
            return float("inf")
        pts = centres[1:]
        nc = pts.shape[1]
        flat = pts.reshape(-1, 2)
        lb = np.linalg.norm(flat[:, None, :] - self.bc[None], axis=2) - self.br[None]
        lb = lb.min(axis=0) - self.radii.max()
        best = np.inf
        for j in np.argsort(lb):
            if lb[j] >= best:
                break
            d = self._sd(int(j), flat)[0].reshape(-1, nc) - self.radii[None]
            best = min(best, float(d.min()))
        return best
