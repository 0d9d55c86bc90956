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

Sub-knots (``substeps`` S >= 1, not in the paper). The knots are dt = 0.5 s apart, and a
footprint whose centres clear a convex wall corner at k and k + 1 can still cut it between
them -- above all on segment 0 (current pose -> knot 1), the part the robot executes before the
next re-plan. So the centres interpolated on every segment,

    c_{k+s} = (1 - s) c_k + s c_{k+1},    s = j / (S + 1),  j = 1..S,  k = 0..H-1

(on segment 0, c_0 is the current pose's, a constant), get the plain constraint
h(c_{k+s}) >= 0 too, linearised the same way with the Jacobian (1 - s) dc_k/dU + s dc_{k+1}/dU
(a point on the chord, so for a convex obstacle the tangent half-plane at its linearisation
point is still conservative). On segment 0 the bound is h(c_s) >= (1 - s) min(h_0, 0): a robot
already inside its margin (h_0 < 0, which no command changes) must leave it along the segment,
not at once, or every answer would be relaxed and the robot would stand there. With a CBF
(gamma > 0) the decay h_k >= gamma h_{k-1} stays between knots, and the sub-knots get the plain
constraint: a decay per sub-step would change what gamma means. S = 0 is the paper's
constraint at the knots only, row for row. The points are ordered knot 0, its S sub-knots,
knot 1, ..., knot H: index p = k (S + 1) + j.

Pruning, for speed: an obstacle's bounding circle gives the lower bound |c - centre| - R <= sd
for all centres in one vectorised operation; only obstacles whose bound comes within
``prune_distance`` of some centre are evaluated exactly, and only (k, i, j) with
h_bar < prune_distance become rows.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from service.arrays import BoolArray, FloatArray, IndexArray
from service.geometry import Box, Circle, Obstacle, Polygon, Segment, box_vertices
from service.geometry import distance_and_gradient as sd_grad
from service.mpc.obstacle_set import obstacle_set
from service.mpc.problem import FootprintCircle

#: sub-knot rows only where the linearisation point is this close (m, beyond radius and margin):
#: a sub-knot lies on a chord between two knots that keep their own rows, so only corners near
#: the chord can cut it, and a DAQP row costs alike whether near or far -- the slack-relaxed QP
#: has one variable per row, and with every sub-knot within the 1 m default prune distance its
#: dense solve took 0.2 s on a slalom (2 shared cores), stalling the robot. A point pruned here
#: that a QP step moves closer is still caught by the consistency check (``violation`` sees it,
#: the next iteration adds its row).
SUBKNOT_PRUNE = 0.25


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


def footprint_offsets(footprint: tuple[FootprintCircle, ...]) -> FloatArray:
    """The circles' offsets (nc, 2), robot frame."""
    return np.array([f.offset for f in footprint], dtype=np.float64).reshape(-1, 2)


def footprint_centres(X: FloatArray, footprint: tuple[FootprintCircle, ...],
                      off: FloatArray | None = None) -> FloatArray:
    """Centres (H + 1, nc, 2) of the footprint circles at the current pose (the local origin)
    and at the predicted local states X (H, >=3); ``off``: :func:`footprint_offsets`, if at
    hand (the field keeps it: it is asked 2-4 times per solve)."""
    off = footprint_offsets(footprint) if off is None else off
    H = X.shape[0]
    poses = np.zeros((H + 1, 3))  # the current pose (the origin), then X's
    poses[1:] = X[:, :3]
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    # written into one array instead of np.stack([rx, ry]) + poses: the same sums, fewer calls
    centres: FloatArray = np.empty((H + 1, off.shape[0], 2))
    centres[..., 0] = c * off[None, :, 0] - s * off[None, :, 1]
    centres[..., 1] = s * off[None, :, 0] + c * off[None, :, 1]
    centres += poses[:, None, :2]
    return centres


@functools.lru_cache(maxsize=64)
def _knot_weights(substeps: int, ndim: int) -> tuple[FloatArray, FloatArray]:
    """s = j / (S + 1), j = 0..S (0 the knot), and 1 - s, shaped (1, S + 1, 1, ...) for an
    (H + 1, ...) array of ``ndim`` axes; read-only (shared by every solve)."""
    s = (np.arange(substeps + 1, dtype=np.float64) / (substeps + 1)).reshape(
        (1, -1, *([1] * (ndim - 1))))
    s1 = 1.0 - s
    s.flags.writeable = False
    s1.flags.writeable = False
    return s, s1


def interpolate_knots(A: FloatArray, substeps: int) -> FloatArray:
    """Knot values A (H + 1, ...) -> (H (S + 1) + 1, ...): after each knot k < H the S points
    (1 - s) A_k + s A_{k+1}, s = j / (S + 1), j = 1..S (linear in A, so it interpolates the
    centres and their Jacobians alike). S = 0 returns A itself."""
    if substeps <= 0:
        return A
    s, s1 = _knot_weights(substeps, A.ndim)
    seg = s1 * A[:-1, None] + s * A[1:, None]  # (H, S + 1, ...)
    out: FloatArray = np.concatenate([seg.reshape((-1, *A.shape[1:])), A[-1:]], axis=0)
    return out


def centre_jacobian(X: FloatArray, J: FloatArray, footprint: tuple[FootprintCircle, ...],
                    off: FloatArray | None = None) -> FloatArray:
    """d c_{k,i} / dU (H + 1, nc, 2, 3H): dp_k + dR(yaw_k) o_i dyaw_k (zero at k = 0);
    ``off`` as in :func:`footprint_centres`."""
    H, _, N = J.shape
    off = footprint_offsets(footprint) if off is None else off
    c, s = np.cos(X[:, 2])[:, None], np.sin(X[:, 2])[:, None]
    # dR/dyaw o = [-s ox - c oy, c ox - s oy]
    dro = np.empty((H, off.shape[0], 2))  # (H, nc, 2)
    dro[..., 0] = -s * off[None, :, 0] - c * off[None, :, 1]
    dro[..., 1] = c * off[None, :, 0] - s * off[None, :, 1]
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
                 origin: FloatArray | None = None, substeps: int = 0,
                 subknot_prune: float = SUBKNOT_PRUNE) -> None:
        self.world = obstacles
        self.origin = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
        c, s = np.cos(self.origin[2]), np.sin(self.origin[2])
        self._R = np.array([[c, -s], [s, c]])  # local -> world rotation
        self._local: dict[int, Obstacle] = {}
        self.radii = np.array([f.radius for f in footprint], dtype=np.float64)
        self.footprint = footprint
        self._off = footprint_offsets(footprint)
        self.margin = float(margin)
        self.prune = float(prune_distance)
        self.gamma = float(gamma)
        self.substeps = int(substeps)
        self.subknot_prune = min(float(subknot_prune), self.prune)
        self._point_cache: dict[int, tuple[IndexArray, FloatArray, FloatArray]] = {}
        # packed (and validated) once per obstacle tuple: vectorised distance queries
        self.packed = obstacle_set(obstacles)
        self.br = self.packed.br
        self.bc = (self.packed.bc - self.origin[:2]) @ self._R  # centres in the local frame
        self._bcx, self._bcy = self.bc[:, 0].copy(), self.bc[:, 1].copy()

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

    def _sd_all(self, idx: IndexArray, pts: FloatArray) -> tuple[FloatArray, FloatArray]:
        """sd (P, m) and local-frame gradients (P, m, 2) of world obstacles ``idx`` at local
        points ``pts`` (P, 2), all in one vectorised query."""
        d, g = self.packed.distance_and_gradient(idx, pts @ self._R.T + self.origin[:2])
        return d, g @ self._R

    def centres(self, X: FloatArray) -> FloatArray:
        """The constrained centres (H (S + 1) + 1, nc, 2) of the predicted local states X: the
        knots' (:func:`footprint_centres`) with the sub-knots between them."""
        return interpolate_knots(footprint_centres(X, self.footprint, self._off),
                                 self.substeps)

    def centre_jacobian(self, X: FloatArray, J: FloatArray) -> FloatArray:
        """d c / dU (H (S + 1) + 1, nc, 2, 3H) at the points of :meth:`centres`."""
        return interpolate_knots(centre_jacobian(X, J, self.footprint, self._off),
                                 self.substeps)

    def _points(self, n_points: int) -> tuple[IndexArray, FloatArray, FloatArray]:
        """For the points p = 1..P of a sequence of ``n_points`` = P + 1: the index of the
        point their CBF refers back to and its gamma (the previous knot and ``gamma`` at a
        knot, 0 at a sub-knot: the plain constraint; S = 0: p - 1 and gamma everywhere), and
        the distance below which the point gets a row (``prune_distance`` at a knot,
        ``subknot_prune`` at a sub-knot). Built once per solve and size (2-5 uses)."""
        hit = self._point_cache.get(n_points)
        if hit is not None:
            return hit
        step = self.substeps + 1
        p = np.arange(1, n_points)
        knot = p % step == 0
        prev = np.where(knot, p - step, 0)
        gam = np.where(knot, self.gamma, 0.0)
        thr = np.where(knot, self.prune, self.subknot_prune)
        for a in (prev, gam, thr):
            a.flags.writeable = False  # shared by every use in this solve
        self._point_cache[n_points] = (prev, gam, thr)
        return prev, gam, thr

    def _pairs(self, n_points: int) -> tuple[IndexArray, FloatArray]:
        """The first two of :meth:`_points`."""
        prev, gam, _ = self._points(n_points)
        return prev, gam

    def _floor(self, near: Near) -> FloatArray | None:
        """The right-hand side (P, nc, m) of the points' constraints beyond the CBF term:
        (1 - s) min(h_0, 0) at the sub-knots of segment 0 (s = p / (S + 1), p = 1..S), 0
        elsewhere; None without sub-knots or when the current pose keeps its margin."""
        if self.substeps <= 0 or not (near.h[0] < 0).any():
            return None
        w = np.zeros(near.h.shape[0] - 1)
        w[: self.substeps] = 1.0 - np.arange(1, self.substeps + 1) / (self.substeps + 1)
        out: FloatArray = w[:, None, None] * np.minimum(near.h[0], 0.0)[None]
        return out

    def clearance_now(self, within: float = float("inf")) -> float:
        """min over circles i and obstacles j of sd_j(o_i) - r_i - margin at the current pose
        (the local origin, where circle i's centre is its offset o_i): exact when it is below
        ``within``, else a lower bound that is at least ``within``; inf without obstacles.

        Only obstacles whose bounding-circle bound (:meth:`lower_bounds`) is below ``within``
        get the exact query: in the open that is none, and the answer costs one norm."""
        if not self.obstacles:
            return float("inf")
        pts = np.array([f.offset for f in self.footprint], dtype=np.float64)
        lb = self.lower_bounds(pts)
        idx = (lb < within).nonzero()[0]
        if idx.shape[0] == 0:
            return float(lb.min())
        d, _ = self._sd_all(idx, pts)
        return float((d - self.radii[:, None]).min()) - self.margin

    def _bound_min(self, pts: FloatArray) -> FloatArray:
        """min over the points ``pts`` (P, 2) of |p - c_j| - R_j (J,), for the obstacles'
        bounding circles (centre c_j, radius R_j): a lower bound of min_p sd_j(p).

        Computed as sqrt(min_p (dx dx + dy dy)) - R_j on the x and y columns. The same bits as
        ``(np.linalg.norm(p - c, axis=-1) - R).min(axis=0)``: the norm of 2 components is that
        sum's square root, and a square root and the subtraction of a constant, both rounded
        monotonically, commute with the minimum. Issue 16: the bound is taken 3-5 times per
        solve over (H (S + 1) + 1) x circles points (125 with the G1's 5 circles at H = 12),
        and the norm's temporaries were ~15 % of a lifted-Koopman ``solve_mpc``."""
        dx = pts[:, 0:1] - self._bcx
        dy = pts[:, 1:2] - self._bcy
        d2 = dx * dx
        d2 += dy * dy
        out: FloatArray = np.sqrt(d2.min(axis=0)) - self.br
        return out

    def lower_bounds(self, centres: FloatArray) -> FloatArray:
        """Lower bound (J,) of min over centres of sd_j - r_i - margin."""
        if not self.obstacles:
            return np.zeros(0)
        lb: FloatArray = self._bound_min(centres.reshape(-1, 2)) - self.radii.max() - self.margin
        return lb

    def near(self, centres: FloatArray, within: float | None = None) -> Near:
        """Exact sd and gradients for the obstacles whose bound is below ``within``."""
        within = self.prune if within is None else within
        H1, nc, _ = centres.shape
        idx = (self.lower_bounds(centres) < within).nonzero()[0]  # np.flatnonzero, 1-D
        if idx.shape[0] == 0:  # nothing near (or no obstacles): no distance query at all
            return Near(idx, np.zeros((H1, nc, 0)), np.zeros((H1, nc, 0, 2)),
                        np.zeros((H1, nc, 0)))
        d, gr = self._sd_all(idx, centres.reshape(-1, 2))
        sd = d.reshape(H1, nc, idx.shape[0])
        g = gr.reshape(H1, nc, idx.shape[0], 2)
        h = sd - self.radii[None, :, None] - self.margin
        return Near(idx, sd, g, h)

    def active(self, near: Near) -> BoolArray:
        """Mask (P, nc, m) of the (point p = 1..P, i, j) that get a constraint row (P = H with
        no sub-knots): h_bar below ``prune_distance`` at a knot, below
        min(``prune_distance``, ``subknot_prune``) at a sub-knot."""
        prev, gam, thr = self._points(near.h.shape[0])
        # subknot_prune <= prune: "below prune and, at a sub-knot, below subknot_prune" is
        # "below the point's threshold"
        act = near.h[1:] < thr[:, None, None]
        if self.gamma > 0:
            act |= (gam > 0)[:, None, None] & (near.h[prev] < self.prune)
        return act

    def violation(self, near: Near) -> float:
        """Largest violation of the imposed constraints (h_k >= gamma h_{k-1} at the knots,
        h >= 0 at the sub-knots, h >= (1 - s) min(h_0, 0) on segment 0) at ``near``."""
        if near.empty:
            return 0.0
        prev, gam = self._pairs(near.h.shape[0])
        v = gam[:, None, None] * near.h[prev] - near.h[1:]
        floor = self._floor(near)
        if floor is not None:
            v = v + floor
        act = self.active(near)
        return float(max(0.0, np.where(act, v, -np.inf).max())) if act.any() else 0.0

    def rows(self, near: Near, Jc: FloatArray, U_bar: FloatArray
             ) -> tuple[FloatArray, FloatArray]:
        """Linearised constraints G U >= b (one row per active (p, i, j)); ``Jc`` from
        :meth:`centre_jacobian`, at the points ``near`` was computed at."""
        N = Jc.shape[-1]
        if near.empty:
            return np.zeros((0, N)), np.zeros(0)
        a = np.einsum("kimd,kidn->kimn", near.g, Jc)  # dh/dU (P+1, nc, m, 3H)
        const = near.h - a @ U_bar  # h ~ const + a U
        coef, rhs = a[1:], -const[1:]
        if self.gamma > 0:
            prev, gam = self._pairs(near.h.shape[0])
            coef = coef - gam[:, None, None, None] * a[prev]
            rhs = rhs + gam[:, None, None] * const[prev]
        floor = self._floor(near)
        if floor is not None:
            rhs = rhs + floor
        act = self.active(near)
        return coef[act], rhs[act]

    def slack_groups(self, near: Near) -> tuple[IndexArray, int]:
        """The slack variable of each row of :meth:`rows` in the relaxed problem, and how many
        there are: one per (segment end knot k, circle i), shared by that circle's rows for
        every obstacle at the knot and at the sub-knots before it on that segment (without
        sub-knots: at the knot). The slack is then the circle's worst miss at that point of the
        plan, the quantity ``violation`` reports.

        Why not one per row (or per obstacle): the relaxed problem is a dense QP with a variable
        per slack. Per (knot, circle, obstacle) a maze's relaxed QP had ~320 slacks beside 24
        commands and took 30-55 ms per solve in DAQP, 150-540 ms per sequential step, and
        blocked the server's event loop that long (issue 13: the maze episodes lost to a
        stalled service); per (knot, circle) it has at most H x circles."""
        act = self.active(near)
        p, i, _ = np.nonzero(act)
        step = max(self.substeps, 0) + 1
        knot = (p + step) // step  # point p (0-based over 1..P) lies on segment ending there
        key = knot * act.shape[1] + i
        uniq, group = np.unique(key, return_inverse=True)
        return group.astype(np.intp), int(uniq.shape[0])

    def min_clearance(self, centres: FloatArray, near: Near | None = None) -> float:
        """Exact min over the points 1..P (the steps 1..H and their sub-knots), circles and
        *all* obstacles of sd - r_i.

        ``near`` (computed at these ``centres``) holds the exact sd of every obstacle whose
        bound came within ``prune`` of them; every other obstacle is at least prune + margin
        away from every circle (its lower bound, radii and margin included, is >= prune), so
        when the nearest of ``near`` is closer than that it is the answer."""
        if not self.obstacles:
            return float("inf")
        if near is not None and not near.empty:
            cand = float((near.sd[1:] - self.radii[None, :, None]).min())
            if cand <= self.prune + self.margin:
                return cand
        pts = centres[1:]
        nc = pts.shape[1]
        flat = pts.reshape(-1, 2)
        lb = self._bound_min(flat) - self.radii.max()
        # bound: the exact value of the obstacle with the lowest lower bound; only obstacles
        # whose lower bound is below it can hold the minimum (one vectorised query for them)
        first = np.array([int(np.argmin(lb))])
        best = float((self._sd_all(first, flat)[0].reshape(-1, nc) - self.radii[None]).min())
        rest = np.flatnonzero(lb < best)
        if rest.shape[0]:
            d = self._sd_all(rest, flat)[0].reshape(-1, nc, rest.shape[0])
            best = min(best, float((d - self.radii[None, :, None]).min()))
        return best
