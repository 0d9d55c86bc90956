"""Pose from motion capture via the ``motioncapture`` package (VICON, OptiTrack, Qualisys, VRPN).

``motioncapture`` is optional and imported only when this source is used. A rigid body's pose
is taken as (x, y) of its position and the yaw of its quaternion; the robot's rigid body must be
defined with its origin above the pelvis and its x axis forward (docs/relay.md).

Velocity filter (:class:`VelocityFilter`): mocap gives poses only. Each new frame gives a
finite difference (dx/dt, dy/dt in the world frame, the wrapped yaw difference / dt); it is
smoothed with a first-order low-pass ``v += a (v_raw - v)``, ``a = dt / (tau + dt)`` (time
constant ``tau`` = 0.05 s by default: removes the mm-level frame-to-frame noise, which at 100+ Hz
makes raw differences noisy by several cm/s, while adding only ~tau of lag), then rotated into
the body frame by the current yaw. Frames with dt <= 0 or a jump faster than ``max_speed``
(a mis-labelled marker) are dropped. Phase is unknown (``None``).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

from sim_client.relay.base import PoseSample, RelayError, world_to_body


def yaw_from_quaternion(w: float, x: float, y: float, z: float) -> float:
    """Heading (rotation about world z) of a unit quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class VelocityFilter:
    """Finite differences + first-order low-pass; see the module docstring."""

    def __init__(self, tau_s: float = 0.05, max_speed: float = 3.0) -> None:
        self.tau_s = tau_s
        self.max_speed = max_speed
        self._prev: tuple[float, float, float, float] | None = None
        self._v = (0.0, 0.0, 0.0)

    def update(self, t: float, px: float, py: float, yaw: float) -> PoseSample | None:
        """Feed one pose (``t`` monotonic seconds); the filtered sample, or None if dropped."""
        if self._prev is None:
            self._prev = (t, px, py, yaw)
            return PoseSample(stamp=t, px=px, py=py, yaw=yaw, vx=0.0, vy=0.0, wz=0.0)
        t0, x0, y0, a0 = self._prev
        dt = t - t0
        if dt <= 0:
            return None
        raw = ((px - x0) / dt, (py - y0) / dt,
               math.atan2(math.sin(yaw - a0), math.cos(yaw - a0)) / dt)
        if math.hypot(raw[0], raw[1]) > self.max_speed:
            return None  # a marker swap or a lost body: keep the previous pose as reference
        a = dt / (self.tau_s + dt)
        self._v = tuple(v + a * (r - v) for v, r in zip(self._v, raw, strict=True))  # type: ignore[assignment]
        self._prev = (t, px, py, yaw)
        vx, vy = world_to_body(self._v[0], self._v[1], yaw)
        return PoseSample(stamp=t, px=px, py=py, yaw=yaw, vx=vx, vy=vy, wz=self._v[2])


class MocapSource:
    """:class:`~sim_client.relay.base.PoseSource` of one named rigid body (thread-driven)."""

    def __init__(self, system: str, hostname: str, body: str,
                 filt: VelocityFilter | None = None) -> None:
        try:
            import motioncapture
        except ImportError as exc:
            raise RelayError("--pose mocap needs the optional 'motioncapture' package "
                             "(pip install motioncapture)") from exc
        self._mc: Any = motioncapture.connect(system, {"hostname": hostname})
        self.body = body
        self.filter = filt or VelocityFilter()
        self._latest: PoseSample | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mocap", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._mc.waitForNextFrame()  # blocks until the next frame of the system
            obj = self._mc.rigidBodies.get(self.body)
            if obj is None:
                continue
            q = obj.rotation
            s = self.filter.update(time.monotonic(), float(obj.position[0]),
                                   float(obj.position[1]),
                                   yaw_from_quaternion(q.w, q.x, q.y, q.z))
            if s is not None:
                self._latest = s

    def latest(self) -> PoseSample | None:
        return self._latest

    def close(self) -> None:
        self._stop.set()
