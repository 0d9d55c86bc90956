"""Pose from the Unitree built-in odometry (``rt/odommodestate``, ``SportModeState_``).

Only published while the robot runs Unitree's built-in locomotion (not under HOMIE).
``velocity`` there is world-frame; the service wants body-frame, so it is rotated by -yaw.
"""

from __future__ import annotations

import threading
import time

from cyclonedds.sub import DataReader

from sim_client.relay.base import PoseSample, world_to_body
from sim_client.relay.unitree import ODOM_TOPIC, DdsDomain, SportModeState_


def sample_from_state(msg: SportModeState_, stamp: float) -> PoseSample:
    """The relay's sample from one odometry message received at ``stamp`` (monotonic)."""
    yaw = float(msg.imu_state.rpy[2])
    vx, vy = world_to_body(float(msg.velocity[0]), float(msg.velocity[1]), yaw)
    return PoseSample(stamp=stamp, px=float(msg.position[0]), py=float(msg.position[1]),
                      yaw=yaw, vx=vx, vy=vy, wz=float(msg.yaw_speed), phase=None)


class UnitreeOdometry:
    """:class:`~sim_client.relay.base.PoseSource` reading ``rt/odommodestate`` in a thread."""

    def __init__(self, domain: DdsDomain, poll_s: float = 0.002) -> None:
        self.reader = DataReader(domain.participant, domain.topic(ODOM_TOPIC, SportModeState_))
        self._latest: PoseSample | None = None
        self._poll_s = poll_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="odom", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msgs = [m for m in self.reader.take(64) if isinstance(m, SportModeState_)]
            if msgs:
                self._latest = sample_from_state(msgs[-1], time.monotonic())
            self._stop.wait(self._poll_s)

    def latest(self) -> PoseSample | None:
        return self._latest

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
