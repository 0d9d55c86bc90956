"""Unit tests of the relay's safety layer and pose filters on a fake clock (no network)."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

from sim_client.relay.base import BackendFailed, PoseSample, RelayError, world_to_body
from sim_client.relay.mocap import VelocityFilter, yaw_from_quaternion
from sim_client.relay.watchdog import DryRunBackend, Limits, Watchdog, stopping_the_robot


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


class Source:
    """Pose source whose sample age the test sets."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.age: float | None = 0.0

    def latest(self) -> PoseSample | None:
        if self.age is None:
            return None
        return PoseSample(self.clock() - self.age, 1.0, 2.0, 0.5, 0.1, 0.0, 0.0)

    def close(self) -> None:
        pass


class Backend:
    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def send(self, vx: float, vy: float, wz: float, ttl: float) -> None:
        self.calls.append(("send", vx, vy, wz, ttl))

    def stop(self) -> None:
        self.calls.append(("stop",))

    def close(self) -> None:
        self.stop()


@pytest.fixture
def rig() -> tuple[Clock, Source, Backend, Watchdog]:
    clock = Clock()
    src, be = Source(clock), Backend()
    wd = Watchdog(src, be, Limits(vx=(-0.2, 0.5)), deadline_s=0.3, clock=clock,
                  sleep=clock.sleep, guard=False)
    return clock, src, be, wd


def test_commands_are_clamped_and_sent_with_the_deadline_as_ttl(rig) -> None:
    _, _, be, wd = rig
    wd.apply((1.0, -1.0, 0.1), 0.1)
    wd.apply((float("nan"), 0.0, 0.0), 0.1)
    assert be.calls == [("send", 0.5, -0.3, 0.1, 0.3), ("send", 0.0, 0.0, 0.0, 0.3)]
    assert [c for _, c in wd.sent] == [(0.5, -0.3, 0.1), (0.0, 0.0, 0.0)]


def test_apply_keeps_a_fixed_tick_schedule(rig) -> None:
    clock, _, _, wd = rig
    t0 = clock.t
    wd.apply((0.1, 0, 0), 0.1)
    assert clock.t == pytest.approx(t0 + 0.1)
    clock.t += 0.04  # the request took 40 ms: the next tick is still at t0 + 0.2
    wd.apply((0.1, 0, 0), 0.1)
    assert clock.t == pytest.approx(t0 + 0.2)
    clock.t += 0.5  # late: no burst of catch-up ticks
    wd.apply((0.1, 0, 0), 0.1)
    assert clock.t == pytest.approx(t0 + 0.7)


def test_stale_planner_stops_the_robot_repeatedly_and_logs_once(rig) -> None:
    clock, _, be, wd = rig
    assert wd.check() is None  # nothing sent yet: nothing to stop
    wd.apply((0.3, 0, 0), 0.1)
    clock.t += 0.15
    assert wd.check() is None
    clock.t += 0.1  # 0.35 s after the last apply
    assert "no planner answer" in wd.check()
    clock.t += 0.05
    wd.check()  # within stop_repeat_s: no second stop yet
    clock.t += 0.06
    wd.check()
    assert be.calls.count(("stop",)) == 2
    assert [i["kind"] for i in wd.incidents] == ["stale"]
    assert wd.incidents[0]["time"].endswith("+00:00") and wd.incidents[0]["t"] > 0
    wd.apply((0.3, 0, 0), 0.1)  # a fresh answer resumes
    assert be.calls[-1][0] == "send" and wd.incidents[-1]["kind"] == "recovered"


def test_stale_pose_stops_instead_of_sending(rig) -> None:
    _, src, be, wd = rig
    src.age = 0.5
    wd.apply((0.3, 0, 0), 0.1)
    assert be.calls == [("stop",)]
    assert "pose is 0.50 s old" in wd.incidents[0]["message"]
    assert "pose" in wd.check()


def test_close_stops_once_and_read_waits_for_the_first_pose(rig) -> None:
    clock, src, be, wd = rig
    s = wd.read()
    assert (s.px, s.py, s.yaw, s.phase, s.fallen) == (1.0, 2.0, 0.5, None, False)
    wd.close("test")
    wd.close("again")
    assert be.calls == [("stop",)] and wd.incidents[-1]["kind"] == "shutdown"
    src.age = None
    wd2 = Watchdog(src, be, first_pose_timeout_s=1.0, clock=clock, sleep=clock.sleep,
                   guard=False)
    with pytest.raises(RelayError, match="no pose received"):
        wd2.read()


def _shutdowns(wd: Watchdog) -> list[str]:
    return [i["message"] for i in wd.incidents if i["kind"] == "shutdown"]


def test_stopping_the_robot_stops_once_on_every_way_out(rig) -> None:
    """Normal end, robot failure, Ctrl-C and a bug each stop the robot exactly once, with the
    reason the operator reads; only the robot failure is absorbed into the outcome."""
    clock, src, be, wd = rig
    with stopping_the_robot(wd, "episode", "interrupted") as st:
        st.outcome = "goal_reached"
    assert (st.outcome, be.calls, _shutdowns(wd)) == (
        "goal_reached", [("stop",)], ["episode ended: goal_reached"])

    be2 = Backend()
    wd2 = Watchdog(src, be2, clock=clock, sleep=clock.sleep, guard=False)
    with stopping_the_robot(wd2, "collection", "completed") as st2:
        raise BackendFailed("lost the robot")
    assert st2.outcome == "robot_error" and be2.calls == [("stop",)]
    assert _shutdowns(wd2) == ["collection ended: robot_error"]

    for exc, first in ((KeyboardInterrupt("signal 15"), "interrupted (signal 15)"),
                       (ValueError("bug"), "exception: ValueError('bug')")):
        be3 = Backend()
        wd3 = Watchdog(src, be3, clock=clock, sleep=clock.sleep, guard=False)
        with pytest.raises(type(exc)), stopping_the_robot(wd3, "episode", "interrupted"):
            raise exc
        assert be3.calls == [("stop",)] and _shutdowns(wd3) == [first]


def test_dry_run_prints_instead_of_sending() -> None:
    out = io.StringIO()
    b = DryRunBackend(out)
    b.send(0.1, 0.0, -0.2, 0.3)
    b.close()
    assert "send vx=+0.100 vy=+0.000 wz=-0.200 ttl=0.30" in out.getvalue()
    assert out.getvalue().strip().endswith("stop")


def test_odometry_velocity_is_rotated_into_the_body_frame() -> None:
    pytest.importorskip("cyclonedds")
    from sim_client.relay.odom import sample_from_state
    from sim_client.relay.unitree import SportModeState_

    assert world_to_body(0.0, 0.4, math.pi / 2) == pytest.approx((0.4, 0.0), abs=1e-12)
    msg = SportModeState_(position=[1.0, 2.0, 0.7], velocity=[-0.3, 0.0, 0.0], yaw_speed=0.2)
    msg.imu_state.rpy = [0.0, 0.0, math.pi]
    s = sample_from_state(msg, 5.0)
    assert (s.px, s.py, s.stamp, s.phase) == (1.0, 2.0, 5.0, None)
    assert (s.vx, s.vy, s.wz) == pytest.approx((0.3, 0.0, 0.2), abs=1e-6)


def test_mocap_velocity_filter_on_synthetic_poses() -> None:
    rng = np.random.default_rng(0)
    f = VelocityFilter(tau_s=0.05)
    dt, yaw0, wz = 0.01, 3.0, 0.3  # heading crosses +-pi: the yaw difference must wrap
    out = []
    for k in range(300):
        t = k * dt
        yaw = math.atan2(math.sin(yaw0 + wz * t), math.cos(yaw0 + wz * t))
        # 0.4 m/s forward along the heading (integrated exactly), 1 mm mocap noise
        x = 0.4 / wz * (math.sin(yaw0 + wz * t) - math.sin(yaw0)) + rng.normal(0, 1e-3)
        y = -0.4 / wz * (math.cos(yaw0 + wz * t) - math.cos(yaw0)) + rng.normal(0, 1e-3)
        out.append(f.update(t, x, y, yaw))
    kept = [s for s in out[100:] if s is not None]
    assert len(kept) == 200  # no frame of the smooth walk is dropped
    tail = np.array([(s.vx, s.vy, s.wz) for s in kept])
    assert np.abs(tail.mean(axis=0) - [0.4, 0.0, 0.3]).max() < 0.02
    assert tail[:, 0].std() < 0.08  # raw differences of 1 mm noise at 100 Hz: ~0.14 m/s
    assert f.update(3.0, 50.0, 0.0, 0.0) is None  # a 50 m jump is a marker error
    assert f.update(2.99, 0.0, 0.0, 0.0) is None  # time going backwards
    assert yaw_from_quaternion(math.cos(0.4), 0, 0, math.sin(0.4)) == pytest.approx(0.8)
