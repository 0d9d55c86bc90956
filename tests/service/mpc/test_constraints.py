import numpy as np
import pytest

from service.geometry import Box, Circle, Polygon, Segment, distance_and_gradient, signed_distance
from service.mpc.constraints import (
    SUBKNOT_PRUNE,
    ObstacleField,
    centre_jacobian,
    footprint_centres,
    interpolate_knots,
    obstacle_to_local,
)
from service.mpc.problem import FootprintCircle

OBSTACLES = (
    Circle((1.0, 2.0), 0.5),
    Box((-1.0, 0.5), (0.6, 0.3), 0.4),
    Polygon(((2.0, -1.0), (3.0, -1.0), (2.5, 0.0))),
    Segment((-2.0, -2.0), (0.0, -1.5)),
)


def test_local_obstacles_keep_their_distances() -> None:
    origin = np.array([0.4, -0.3, 1.1])
    pts = np.random.default_rng(1).uniform(-3, 3, size=(50, 2))
    c, s = np.cos(origin[2]), np.sin(origin[2])
    local = (pts - origin[:2]) @ np.array([[c, -s], [s, c]])
    for o in OBSTACLES:
        np.testing.assert_allclose(signed_distance(obstacle_to_local(o, origin), local),
                                   signed_distance(o, pts), atol=1e-12)


def test_lower_bounds_are_below_every_distance_and_the_norm_bit_for_bit() -> None:
    """The bounding-circle bound holds (<= sd - r - margin for every circle and point), and
    its sqrt(dx dx + dy dy) form gives the same bits as the np.linalg.norm it replaced (issue
    16: no behaviour change)."""
    fp = (FootprintCircle((0.2, 0.0), 0.2), FootprintCircle((-0.2, 0.0), 0.15))
    fld = ObstacleField(OBSTACLES, fp, 0.05, 0.5, 0.0, np.array([0.4, -0.3, 1.1]))
    cen = footprint_centres(np.random.default_rng(11).uniform(-3, 3, size=(9, 6)), fp)
    lb = fld.lower_bounds(cen)
    pts = cen.reshape(-1, 2)
    norm = np.linalg.norm(pts[:, None, :] - fld.bc[None], axis=2) - fld.br[None]
    np.testing.assert_array_equal(lb, norm.min(axis=0) - fld.radii.max() - fld.margin)
    for j in range(len(OBSTACLES)):
        for i, f in enumerate(fp):
            sd = signed_distance(fld.local(j), cen[:, i])
            assert np.all(lb[j] <= sd - f.radius - fld.margin + 1e-12)


def test_min_clearance_is_exact_despite_pruning() -> None:
    fp = (FootprintCircle((0.2, 0.0), 0.2), FootprintCircle((-0.2, 0.0), 0.15))
    fld = ObstacleField(OBSTACLES, fp, 0.05, 0.5, 0.0)
    X = np.random.default_rng(2).uniform(-2, 2, size=(7, 6))
    cen = footprint_centres(X, fp)
    brute = min(float(np.min(signed_distance(o, cen[1:, i]) - f.radius))
                for o in OBSTACLES for i, f in enumerate(fp))
    assert np.isclose(fld.min_clearance(cen), brute)


def test_min_clearance_from_the_near_distances_is_the_exact_minimum() -> None:
    fp = (FootprintCircle((0.2, 0.0), 0.2), FootprintCircle((-0.2, 0.0), 0.15))
    rng = np.random.default_rng(7)
    reused = 0
    for prune in (0.05, 0.5, 3.0):  # small prune: often nothing near, the full search runs
        fld = ObstacleField(OBSTACLES, fp, 0.05, prune, 0.0)
        for _ in range(20):
            X = rng.uniform(-2.5, 2.5, size=(7, 6))
            cen = footprint_centres(X, fp)
            brute = min(float(np.min(signed_distance(o, cen[1:, i]) - f.radius))
                        for o in OBSTACLES for i, f in enumerate(fp))
            near = fld.near(cen)
            reused += not near.empty
            assert np.isclose(fld.min_clearance(cen, near), brute, rtol=0, atol=1e-12)
    assert reused > 0


# ------------------------------------------------------------------ sub-knot constraints

FP2 = (FootprintCircle((0.2, 0.05), 0.2), FootprintCircle((-0.2, 0.0), 0.15))


def _random_linearisation(rng: np.random.Generator, H: int) -> tuple[np.ndarray, np.ndarray]:
    X = rng.uniform(-1.5, 1.5, size=(H, 6))
    J = rng.normal(size=(H, 6, 3 * H))
    return X, J


def _brute_rows(X: np.ndarray, J: np.ndarray, U_bar: np.ndarray, fp: tuple, obstacles: tuple,
                margin: float, gamma: float, S: int) -> tuple[np.ndarray, np.ndarray]:
    """The rows by the definition, one (segment, fraction, circle, obstacle) at a time: the
    centre c = (1 - s) c_k + s c_{k+1} and its Jacobian (1 - s) Jc_k + s Jc_{k+1}; at a knot
    (s = 0, k >= 1) h_k - gamma h_{k-1} >= 0, at a sub-knot h >= 0, on segment 0
    h >= (1 - s) min(h_0, 0)."""
    H = X.shape[0]
    cen = footprint_centres(X, fp)
    Jc = centre_jacobian(X, J, fp)
    pts = []  # (centre (nc, 2), Jacobian (nc, 2, N), previous knot index or None, floor w)
    for k in range(H):
        for j in range(S + 1):
            s = j / (S + 1)
            pts.append(((1 - s) * cen[k] + s * cen[k + 1], (1 - s) * Jc[k] + s * Jc[k + 1],
                        None if j else k - 1, (1 - s) if (k == 0 and j) else 0.0))
    pts.append((cen[H], Jc[H], H - 1, 0.0))
    knot_pts = [pts[k * (S + 1)] for k in range(H + 1)]
    G, b = [], []

    def lin(c: np.ndarray, Jci: np.ndarray, i: int, o) -> tuple[np.ndarray, float]:
        d, g = distance_and_gradient(o, c[None])
        a = g[0] @ Jci
        return a, float(d[0] - fp[i].radius - margin - a @ U_bar)  # h ~ const + a U

    # the same order as ObstacleField.rows: point, circle, obstacle
    for p in range(1, len(pts)):
        c, Jp, prev, w = pts[p]
        for i in range(len(fp)):
            for o in obstacles:
                a, const = lin(c[i], Jp[i], i, o)
                if prev is not None and gamma > 0:
                    a0, const0 = lin(knot_pts[prev][0][i], knot_pts[prev][1][i], i, o)
                    a, const = a - gamma * a0, const - gamma * const0
                h0 = float(distance_and_gradient(o, cen[0, i][None])[0][0]) - fp[i].radius \
                    - margin
                G.append(a)
                b.append(-const + w * min(h0, 0.0))
    return np.array(G), np.array(b)


def test_interpolate_knots_known_values() -> None:
    A = np.array([[0.0, 10.0], [1.0, 20.0], [3.0, 0.0]])
    np.testing.assert_array_equal(interpolate_knots(A, 0), A)
    np.testing.assert_allclose(interpolate_knots(A, 1)[:, 0], [0.0, 0.5, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(interpolate_knots(A, 3)[:, 1],
                               [10, 12.5, 15, 17.5, 20, 15, 10, 5, 0])


#: a circle the current pose's first footprint circle is 0.02 m inside the margin of
TOUCHING = (*OBSTACLES, Circle((0.2, 0.36), 0.1))


@pytest.mark.parametrize("obstacles", [OBSTACLES, TOUCHING])
@pytest.mark.parametrize("gamma", [0.0, 0.4])
@pytest.mark.parametrize("S", [0, 1, 3])
def test_rows_are_the_definition_and_every_point_counts(obstacles: tuple, gamma: float,
                                                         S: int) -> None:
    rng = np.random.default_rng(11 + S)
    H = 5
    X, J = _random_linearisation(rng, H)
    U_bar = rng.normal(size=3 * H)
    # nothing pruned
    fld = ObstacleField(obstacles, FP2, 0.03, 1e6, gamma, substeps=S, subknot_prune=1e6)
    cen = fld.centres(X)
    assert cen.shape == (H * (S + 1) + 1, len(FP2), 2)
    near = fld.near(cen)
    G, b = fld.rows(near, fld.centre_jacobian(X, J), U_bar)
    # one row per point p = 1..H (S + 1), circle and obstacle
    assert G.shape == (H * (S + 1) * len(FP2) * len(obstacles), 3 * H)
    Gb, bb = _brute_rows(X, J, U_bar, FP2, obstacles, 0.03, gamma, S)
    np.testing.assert_allclose(G, Gb, atol=1e-9)
    np.testing.assert_allclose(b, bb, atol=1e-9)


def test_sub_knot_rows_are_pruned_closer_and_violations_still_seen() -> None:
    rng = np.random.default_rng(3)
    H, S = 5, 2
    X, J = _random_linearisation(rng, H)
    U_bar = rng.normal(size=3 * H)
    full = ObstacleField(OBSTACLES, FP2, 0.03, 1.0, 0.0, substeps=S, subknot_prune=1.0)
    fld = ObstacleField(OBSTACLES, FP2, 0.03, 1.0, 0.0, substeps=S)
    assert fld.subknot_prune == SUBKNOT_PRUNE < 1.0
    near = fld.near(fld.centres(X))
    knot = np.arange(1, H * (S + 1) + 1) % (S + 1) == 0
    h = near.h[1:]
    expect = np.where(knot[:, None, None], h < 1.0, h < SUBKNOT_PRUNE)
    np.testing.assert_array_equal(fld.active(near), expect)
    G, _ = fld.rows(near, fld.centre_jacobian(X, J), U_bar)
    assert G.shape[0] == int(expect.sum()) < int((h < 1.0).sum())
    # every violated point has h < 0 < SUBKNOT_PRUNE: pruning changes no violation
    assert fld.violation(near) == full.violation(full.near(full.centres(X)))


def test_relaxed_slacks_are_one_per_knot_and_circle() -> None:
    """One slack per (segment end knot, circle): that circle's rows for every obstacle at the
    knot and at the sub-knots before it (without sub-knots: at the knot), so the relaxed QP has
    at most H x circles slack variables whatever the number of obstacles."""
    rng = np.random.default_rng(4)
    H = 4
    X, _ = _random_linearisation(rng, H)
    for S in (0, 2):
        fld = ObstacleField(OBSTACLES, FP2, 0.03, 1e6, 0.0, substeps=S, subknot_prune=1e6)
        near = fld.near(fld.centres(X))
        group, n = fld.slack_groups(near)
        m = H * (S + 1) * len(FP2) * len(OBSTACLES)
        assert group.shape == (m,) and len(OBSTACLES) > 1
        assert n == H * len(FP2)
        p, i, _ = np.nonzero(fld.active(near))
        seg = p // (S + 1)  # 0-based segment of point p + 1
        for g in range(n):  # a group: one segment and circle, all its points and obstacles
            rows = group == g
            assert rows.sum() == (S + 1) * len(OBSTACLES)
            assert len({*zip(seg[rows], i[rows], strict=True)}) == 1


@pytest.mark.parametrize("gamma", [0.0, 0.4])
def test_no_substeps_is_the_paper_constraint_exactly(gamma: float) -> None:
    """substeps = 0: the knots' centres, active mask, rows and violation of the constraint
    h_k >= gamma h_{k-1}, k = 1..H (bit for bit what the controller did before sub-knots)."""
    rng = np.random.default_rng(5)
    H = 6
    X, J = _random_linearisation(rng, H)
    U_bar = rng.normal(size=3 * H)
    fld = ObstacleField(OBSTACLES, FP2, 0.05, 0.6, gamma)
    assert fld.substeps == 0
    cen = fld.centres(X)
    np.testing.assert_array_equal(cen, footprint_centres(X, FP2))
    Jc = fld.centre_jacobian(X, J)
    np.testing.assert_array_equal(Jc, centre_jacobian(X, J, FP2))
    near = fld.near(cen)
    act = near.h[1:] < 0.6
    if gamma > 0:
        act |= near.h[:-1] < 0.6
    np.testing.assert_array_equal(fld.active(near), act)
    a = np.einsum("kimd,kidn->kimn", near.g, Jc)
    const = near.h - a @ U_bar
    G, b = fld.rows(near, Jc, U_bar)
    np.testing.assert_array_equal(G, (a[1:] - gamma * a[:-1])[act])
    np.testing.assert_array_equal(b, (-const[1:] + gamma * const[:-1])[act])
    v = gamma * near.h[:-1] - near.h[1:]
    assert fld.violation(near) == max(0.0, float(np.max(np.where(act, v, -np.inf))))


def test_a_pose_inside_its_margin_must_leave_it_along_segment_0() -> None:
    """The pose 0.02 m inside the margin (h_0 = -0.02, a constant): segment 0's sub-knots are
    bounded by (1 - s) h_0, so standing still violates them by s |h_0| at most (the knot
    1's plain constraint by |h_0|) and walking away satisfies them; plain h >= 0 at the
    sub-knots would be violated near the pose by any command."""
    fp = (FootprintCircle((0.2, 0.05), 0.2),)
    fld = ObstacleField((Circle((0.2, 0.36), 0.1),), fp, 0.03, 1.0, 0.0, substeps=3)
    stand = np.zeros((1, 6))
    near = fld.near(fld.centres(stand))
    assert near.h[0, 0, 0] == pytest.approx(-0.02, abs=1e-9)
    assert fld.violation(near) == pytest.approx(0.02, abs=1e-9)  # knot 1 (s = 1)
    away = np.array([[0.0, -0.1, 0.0, 0.0, 0.0, 0.0]])  # 0.1 m away from the circle
    assert fld.violation(fld.near(fld.centres(away))) == 0.0


# a box x in [0.3, 0.7], y in [0.05, 0.45]; one circle of 0.1 m at the base
CORNER_BOX = (Box((0.5, 0.25), (0.4, 0.4), 0.0),)
DOT = (FootprintCircle((0.0, 0.0), 0.1),)


@pytest.mark.parametrize(("S", "violation"), [(0, 0.0), (1, 0.05), (3, 0.05)])
def test_a_chord_through_a_box_corner_is_refused_only_with_substeps(S: int,
                                                                    violation: float) -> None:
    """Segment 0 from the pose (0, 0) to knot 1 at (1, 1): both ends clear the box (h = 0.204
    and 0.5265; the pose's is a constant, no row), the chord does not: at (0.25, 0.25) and
    (0.5, 0.5) the circle is 0.05 m in (sd 0.05 to the box's left and top edges). With
    sub-knots the constraints see it, and their rows, linearised at that very trajectory, are
    violated by the same 0.05 m."""
    X = np.array([[1.0, 1.0, 0.0, 0.0, 0.0, 0.0]])
    J = np.zeros((1, 6, 3))
    J[0, :3, :3] = 0.5 * np.eye(3)  # x_1 = dt u_0 with dt = 0.5 (U_bar = [2, 2, 0])
    U_bar = np.array([2.0, 2.0, 0.0])
    fld = ObstacleField(CORNER_BOX, DOT, 0.0, 1.0, 0.0, substeps=S)
    near = fld.near(fld.centres(X))
    assert fld.violation(near) == pytest.approx(violation, abs=1e-12)
    G, b = fld.rows(near, fld.centre_jacobian(X, J), U_bar)
    assert G.shape[0] == S + 1
    assert float(np.min(G @ U_bar - b)) == pytest.approx(-violation if S else 0.5265, abs=1e-3)
