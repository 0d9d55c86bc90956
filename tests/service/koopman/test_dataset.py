import numpy as np
import pytest

from service.errors import DatasetError
from service.koopman.dataset import build_windows, split_by_trajectory
from service.koopman.spec import DatasetSpec
from service.koopman.trajectory import Trajectory
from tests.helpers import synthetic_trajectory


def test_window_count_and_transitions() -> None:
    traj = synthetic_trajectory(0, duration=20.0)  # 1001 samples at 50 Hz
    ws = build_windows([traj], DatasetSpec(window=16, window_stride=1), phase=True)
    span = 15 * 25
    assert ws.n_windows == 1001 - span
    assert ws.transitions == ws.n_windows * 15
    ws5 = build_windows([traj], DatasetSpec(window=16, window_stride=5), phase=True)
    assert ws5.n_windows == len(range(0, 1001 - span, 5))


def test_windows_start_at_origin_in_local_frame_and_keep_body_velocities() -> None:
    traj = synthetic_trajectory(1, duration=20.0, yaw0=2.5)
    ws = build_windows([traj], DatasetSpec(window=4), phase=True)
    x, u = next(ws.iter_chunks(64))
    np.testing.assert_allclose(x[:, 0, :3], 0.0, atol=1e-12)
    # window 10 starts at raw sample 10; its second state is raw sample 35
    raw = traj.state
    yaw0 = np.unwrap(raw[:, 2])[10]
    d = raw[35, :2] - raw[10, :2]
    c, s = np.cos(-yaw0), np.sin(-yaw0)
    np.testing.assert_allclose(x[10, 1, :2], [c * d[0] - s * d[1], s * d[0] + c * d[1]])
    np.testing.assert_allclose(x[10, 1, 3:6], raw[35, 3:6])
    assert traj.phase is not None
    ang = 2 * np.pi * traj.phase[35]
    np.testing.assert_allclose(x[10, 1, 6:], [np.sin(ang), np.cos(ang)])
    assert u.shape == (x.shape[0], 3, 3)


def test_command_of_a_step_is_its_time_average() -> None:
    traj = synthetic_trajectory(2, duration=10.0)
    ws = build_windows([traj], DatasetSpec(window=3), phase=False)
    _, u = next(ws.iter_chunks(8))
    np.testing.assert_allclose(u[3, 1], traj.command[3 + 25 : 3 + 50].mean(axis=0))


def test_yaw_is_unwrapped_across_pi() -> None:
    n = 501
    t = np.arange(n) / 50.0
    yaw = np.angle(np.exp(1j * (3.0 + 0.8 * t)))  # crosses +pi -> -pi
    state = np.column_stack([np.zeros(n), np.zeros(n), yaw, np.zeros(n), np.zeros(n),
                             np.full(n, 0.8)])
    traj = Trajectory(t, state, np.tile([0.0, 0.0, 0.8], (n, 1)))
    ws = build_windows([traj], DatasetSpec(window=8), phase=False)
    for x, _ in ws.iter_chunks(1000):
        np.testing.assert_allclose(np.diff(x[:, :, 2], axis=1), 0.4, atol=1e-9)


def test_non_integer_dt_is_refused_naming_dt() -> None:
    with pytest.raises(DatasetError) as e:
        build_windows([synthetic_trajectory(0, 5.0)], DatasetSpec(dt=0.51), phase=False)
    assert e.value.field == "dt"


def test_too_short_for_one_window() -> None:
    with pytest.raises(DatasetError) as e:
        build_windows([synthetic_trajectory(0, 5.0)], DatasetSpec(window=16), phase=False)
    assert e.value.field == "window" and "7.5" in e.value.message


def test_phase_required_for_phase_augmentation() -> None:
    traj = synthetic_trajectory(0, 10.0, phase=False)
    with pytest.raises(DatasetError, match="no phase column"):
        build_windows([traj], DatasetSpec(window=4), phase=True)


def test_split_is_by_trajectory_deterministic_and_disjoint() -> None:
    tr, va = split_by_trajectory(10, 0.2, seed=3)
    assert (tr, va) == split_by_trajectory(10, 0.2, seed=3)
    assert len(va) == 2 and not set(tr) & set(va) and sorted(tr + va) == list(range(10))
    with pytest.raises(DatasetError):
        split_by_trajectory(1, 0.2, seed=0)
