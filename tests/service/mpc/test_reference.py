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


def _build_reference_before(wp: np.ndarray, pos: np.ndarray, yaw: float, speed: float,
                            dt: float, horizon: int) -> np.ndarray:
    """build_reference as it was before issue 16's fusion (np.linalg.norm, np.diff, per-step
    arctan2 and an unconditional np.unwrap): the fused one must give the same numbers."""
    from service.koopman.frames import wrap_angle

    if wp.shape[0] == 1:
        wp = np.vstack([pos, wp])
    keep = np.concatenate([[True], np.linalg.norm(np.diff(wp, axis=0), axis=1) > 1e-9])
    wp = wp[keep]
    out = np.zeros((horizon + 1, 6))
    if wp.shape[0] == 1:
        out[:, :2] = wp[0]
        out[:, 2] = yaw
        return out
    seg = np.diff(wp, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    t = np.clip(np.sum((pos - wp[:-1]) * seg, axis=1) / lengths**2, 0.0, 1.0)
    dist = np.linalg.norm(wp[:-1] + t[:, None] * seg - pos, axis=1)
    i = len(dist) - 1 - int(np.argmin(dist[::-1]))
    s0 = float(cum[i] + t[i] * lengths[i])
    s = np.minimum(s0 + speed * dt * np.arange(horizon + 1), cum[-1])
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, wp.shape[0] - 2)
    d = wp[k + 1] - wp[k]
    frac = (s - cum[k]) / np.maximum(cum[k + 1] - cum[k], 1e-12)
    out[:, :2] = wp[k] + frac[:, None] * d
    out[:, 2] = yaw + np.unwrap(wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - yaw))
    vel = np.diff(out[:, :3], axis=0) / dt
    c, sn = np.cos(out[:-1, 2]), np.sin(out[:-1, 2])
    out[:-1, 3] = c * vel[:, 0] + sn * vel[:, 1]
    out[:-1, 4] = -sn * vel[:, 0] + c * vel[:, 1]
    out[:-1, 5] = vel[:, 2]
    out[-1, 3:] = out[-2, 3:] if horizon > 0 else 0.0
    return out


def test_fused_reference_equals_the_step_by_step_one() -> None:
    """Random polylines (repeated vertices, a single point, sharp turns that need the unwrap,
    headings far from the path's): the same reference to 1e-12."""
    rng = np.random.default_rng(0)
    for trial in range(400):
        n = int(rng.integers(1, 10))
        wp = np.cumsum(rng.normal(size=(n, 2)) * rng.uniform(0.01, 3.0), axis=0)
        if n > 2 and trial % 5 == 0:
            wp[1] = wp[0]
        pos = rng.normal(size=2) * 2.0
        yaw, H = float(rng.uniform(-7.0, 7.0)), int(rng.integers(0, 16))
        np.testing.assert_allclose(build_reference(wp, pos, yaw, 0.5, 0.5, H),
                                   _build_reference_before(wp, pos, yaw, 0.5, 0.5, H),
                                   rtol=0, atol=1e-12)
