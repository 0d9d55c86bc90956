import numpy as np
import pytest

from service.errors import InvalidInput
from service.geometry import (
    Box,
    Circle,
    Obstacle,
    Polygon,
    Segment,
    distance_and_gradient,
    min_signed_distance,
    validate,
)


def test_circle_distance_and_gradient() -> None:
    d, g = distance_and_gradient(Circle((1.0, 0.0), 0.5), np.array([[3.0, 0.0], [1.0, 0.2]]))
    np.testing.assert_allclose(d, [1.5, -0.3])
    np.testing.assert_allclose(g[0], [1.0, 0.0])


def test_rotated_box_matches_polygon_and_is_negative_inside() -> None:
    box = Box((0.0, 0.0), (2.0, 1.0), yaw=np.pi / 2)  # 1 wide in x, 2 tall in y after rotation
    pts = np.array([[0.0, 2.0], [1.5, 0.0], [0.0, 0.0], [0.4, 0.0]])
    d, _ = distance_and_gradient(box, pts)
    np.testing.assert_allclose(d, [1.0, 1.0, -0.5, -0.1], atol=1e-12)
    poly = Polygon(((-0.5, -1.0), (0.5, -1.0), (0.5, 1.0), (-0.5, 1.0)))
    np.testing.assert_allclose(distance_and_gradient(poly, pts)[0], d, atol=1e-12)


def test_segment_distance_and_corner_gradient() -> None:
    d, g = distance_and_gradient(Segment((0.0, 0.0), (1.0, 0.0)), np.array([[2.0, 1.0]]))
    np.testing.assert_allclose(d, [np.sqrt(2.0)])
    np.testing.assert_allclose(g[0], [1 / np.sqrt(2), 1 / np.sqrt(2)])


def test_gradient_matches_finite_differences() -> None:
    rng = np.random.default_rng(0)
    shapes: list[Obstacle] = [Circle((0.3, 0.1), 0.4), Box((0.0, 0.5), (1.0, 0.3), 0.7),
              Polygon(((0, 0), (1, 0), (0.5, 1))), Segment((-1.0, 0.0), (0.0, 1.0))]
    for s in shapes:
        p = rng.uniform(-2, 2, size=(50, 2))
        _, g = distance_and_gradient(s, p)
        h = 1e-6
        ex, ey = np.array([h, 0.0]), np.array([0.0, h])
        fd = np.column_stack([
            distance_and_gradient(s, p + ex)[0] - distance_and_gradient(s, p - ex)[0],
            distance_and_gradient(s, p + ey)[0] - distance_and_gradient(s, p - ey)[0],
        ]) / (2 * h)
        np.testing.assert_allclose(g, fd, atol=1e-4)


def test_min_distance_over_obstacles() -> None:
    obs = [Circle((0, 0), 1.0), Circle((5, 0), 1.0)]
    np.testing.assert_allclose(min_signed_distance(obs, np.array([[2.0, 0.0]])), [1.0])
    assert np.isinf(min_signed_distance([], np.zeros((1, 2))))[0]


@pytest.mark.parametrize("obs", [Circle((0, 0), -1.0), Box((0, 0), (0.0, 1.0)),
                                 Polygon(((0, 0), (1, 0))), Segment((1, 1), (1, 1)),
                                 Polygon(((0, 0), (2, 0), (1, 0.2), (1, 2))),
                                 Circle((np.nan, 0), 1.0)])
def test_invalid_shapes_are_refused(obs) -> None:
    with pytest.raises(InvalidInput):
        validate(obs)
