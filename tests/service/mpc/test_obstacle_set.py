"""The packed, vectorised obstacle queries against the per-shape reference (issue 16)."""

import numpy as np
import pytest

from service.errors import InvalidInput
from service.geometry import Box, Circle, Obstacle, Polygon, Segment, distance_and_gradient
from service.mpc.obstacle_set import CACHE_SIZE, ObstacleSet, obstacle_set

#: every kind, polygons of different vertex counts (padding), points inside and outside
SHAPES: tuple[Obstacle, ...] = (
    Circle((1.0, 2.0), 0.5),
    Box((-1.0, 0.5), (0.6, 0.3), 0.4),
    Polygon(((2.0, -1.0), (3.0, -1.0), (2.5, 0.0))),
    Segment((-2.0, -2.0), (0.0, -1.5)),
    Polygon(((0.0, 3.0), (1.0, 3.2), (1.4, 4.0), (0.8, 4.6), (-0.2, 4.1), (-0.4, 3.5))),
    Circle((-2.5, 2.5), 0.2),
    Box((0.3, -0.4), (2.0, 0.5), -1.2),
)


def test_distances_and_gradients_match_the_reference() -> None:
    rng = np.random.default_rng(3)
    pts = np.vstack([rng.uniform(-3.5, 3.5, size=(400, 2)),
                     np.array([[1.0, 2.0], [-1.0, 0.5], [2.5, -0.6], [0.3, -0.4]])])
    packed = ObstacleSet(SHAPES)
    sd, g = packed.distance_and_gradient(np.arange(len(SHAPES)), pts)
    for j, o in enumerate(SHAPES):
        d_ref, g_ref = distance_and_gradient(o, pts)
        np.testing.assert_allclose(sd[:, j], d_ref, atol=1e-12)
        np.testing.assert_allclose(g[:, j], g_ref, atol=1e-12)
    assert np.any(sd < 0)  # some points are inside, so the sign is exercised


def test_a_subset_in_any_order_is_the_same_columns() -> None:
    pts = np.random.default_rng(4).uniform(-3, 3, size=(30, 2))
    packed = ObstacleSet(SHAPES)
    full = packed.distance_and_gradient(np.arange(len(SHAPES)), pts)
    idx = np.array([6, 0, 3])
    sub = packed.distance_and_gradient(idx, pts)
    np.testing.assert_array_equal(sub[0], full[0][:, idx])
    np.testing.assert_array_equal(sub[1], full[1][:, idx])
    assert packed.distance_and_gradient(np.zeros(0, dtype=np.int64), pts)[0].shape == (30, 0)


def test_bounding_circles_contain_the_shapes() -> None:
    packed = ObstacleSet(SHAPES)
    rng = np.random.default_rng(5)
    pts = rng.uniform(-4, 4, size=(2000, 2))
    for j, o in enumerate(SHAPES):
        d = distance_and_gradient(o, pts)[0]
        lower = np.linalg.norm(pts - packed.bc[j], axis=1) - packed.br[j]
        assert np.all(lower <= d + 1e-12)


def test_the_cache_is_by_identity_and_refuses_bad_shapes() -> None:
    a = obstacle_set(SHAPES)
    assert obstacle_set(SHAPES) is a
    assert obstacle_set(tuple(SHAPES)) is a  # tuple(t) is t for a tuple
    assert obstacle_set(tuple(list(SHAPES))) is not a  # an equal but new tuple: packed again
    bad = (Circle((0.0, 0.0), 1.0), Circle((float("nan"), 0.0), 1.0))
    for _ in range(2):  # not cached after failing: fails every time
        with pytest.raises(InvalidInput) as exc:
            obstacle_set(bad)
        assert exc.value.field == "obstacles[1].center"
    for _ in range(CACHE_SIZE + 5):  # bounded
        obstacle_set((Circle((0.0, 0.0), 1.0),))
