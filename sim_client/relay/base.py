"""The hardware-side contracts of the relay: a pose source and a command backend.

They are deliberately smaller than the loop's :class:`sim_client.nav.loop.StateSource` /
:class:`~sim_client.nav.loop.CommandSink`: hardware gives *samples* with a receive time (which
may be old) and takes commands with a time-to-live. :class:`sim_client.relay.watchdog.Watchdog`
adapts them to the loop's interfaces and adds the staleness checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from sim_client.errors import SimClientError


def world_to_body(vx_w: float, vy_w: float, yaw: float) -> tuple[float, float]:
    """Rotate a world-frame planar velocity into the body (heading) frame."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx_w + s * vy_w, -s * vx_w + c * vy_w


class RelayError(SimClientError):
    """The relay cannot start or continue (no pose, no robot, bad configuration)."""


class BackendFailed(RelayError):
    """The robot side refuses our commands (error answers in a row, a non-walking mode): the
    episode ends (``robot_error``) after the robot was told to stop."""


@dataclass(frozen=True)
class PoseSample:
    """One planar state of the robot.

    ``px, py, yaw`` in the world (odometry or mocap) frame; ``vx, vy, wz`` in the body frame
    (what the service expects); ``phase`` in [0, 1) when the backend knows the gait phase, else
    ``None`` (then the service must use a model without phase). ``stamp`` is the *receive* time on
    this machine's monotonic clock (``time.monotonic()``): robot clocks are not synchronised
    with the laptop, and the watchdog needs the age of the sample here.
    """

    stamp: float
    px: float
    py: float
    yaw: float
    vx: float
    vy: float
    wz: float
    phase: float | None = None


class PoseSource(Protocol):
    """Latest pose of the robot, updated in the background."""

    def latest(self) -> PoseSample | None:
        """The newest sample, or ``None`` before the first one arrived."""
        ...

    def close(self) -> None:
        """Release sockets/threads."""
        ...


class Backend(Protocol):
    """Something that walks the robot: a body-frame velocity with a time-to-live, and stop."""

    def send(self, vx: float, vy: float, wz: float, ttl: float) -> None:
        """Walk at (vx, vy, wz) m/s, m/s, rad/s; the robot side stops by itself after ``ttl``
        seconds where the backend supports it (Unitree: the ``duration`` of SetVelocity; HOMIE:
        our own publisher thread switches to zeros)."""
        ...

    def stop(self) -> None:
        """Zero velocity now (stand). Must be safe to call repeatedly and after errors."""
        ...

    def close(self) -> None:
        """Stop, then release sockets/threads."""
        ...
