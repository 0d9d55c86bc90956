import numpy as np

from service.mpc.reference import build_reference, project_on_polyline


def test_projection_and_speed_along_a_polyline() -> None:
    wp = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    s0, cum = project_on_polyline(wp, np.array([1.0, 0.3]))
    assert np.isclose(s0, 1.0) and np.allclose(cum, [0, 2, 4])
    ref = build_reference(wp, np.array([1.0, 0.3]), 0.0, 0.5, 0.5, 8)
    # starts at the projection, moves 0.25 m per step, turns the corner, stops at the end
    np.testing.assert_allclose(ref[0, :2], [1.0, 0.0])
    np.testing.assert_allclose(ref[4, :2], [2.0, 0.0])
    np.testing.assert_allclose(ref[6, :2], [2.0, 0.5])
    np.testing.assert_allclose(ref[-1, :2], [2.0, 1.0])
    assert np.isclose(ref[0, 2], 0.0) and np.isclose(ref[-1, 2], np.pi / 2)
    assert np.isclose(ref[0, 3], 0.5)  # body-frame reference speed


def test_headings_are_continuous_with_the_current_heading() -> None:
    # path heading pi (west); the robot faces -3 rad: the reference yaw stays near -3, not +pi
    ref = build_reference(np.array([[0.0, 0.0], [-3.0, 0.0]]), np.zeros(2), -3.0, 0.4, 0.5, 4)
    assert np.allclose(ref[:, 2], -np.pi)


def test_a_single_waypoint_is_a_segment_from_the_robot() -> None:
    ref = build_reference(np.array([[0.0, 1.0]]), np.zeros(2), 0.0, 0.4, 0.5, 10)
    np.testing.assert_allclose(ref[1, :2], [0.0, 0.2])
    np.testing.assert_allclose(ref[-1, :2], [0.0, 1.0])
    assert np.isclose(ref[1, 2], np.pi / 2)
