import numpy as np

from service.geometry import Box, Circle, Polygon, Segment, signed_distance
from service.mpc.constraints import ObstacleField, footprint_centres, obstacle_to_local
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
