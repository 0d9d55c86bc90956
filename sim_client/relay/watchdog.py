"""Client-side safety between the shared navigation loop and a real robot backend.

:class:`Watchdog` is the loop's :class:`~sim_client.nav.loop.StateSource` *and*
:class:`~sim_client.nav.loop.CommandSink` on hardware:

* ``read()`` returns the pose source's latest sample with ``t`` = wall-clock seconds since the
  relay started (so the loop's robot time is wall time);
* ``apply(cmd, duration)`` clamps ``cmd`` to :class:`Limits`, sends it with ``ttl`` = the deadline
  (so the robot's own timeout is a second watchdog), and sleeps until the next tick of a fixed
  schedule (the loop rate is kept even when a request took part of the period).

A guard thread checks every ``check_period_s`` (20 ms) that the planner's last answer (the last
``apply``: the loop calls it once per replan with the command it just decided, zero after any
failure) and the pose are younger than ``deadline_s`` (0.3 s); otherwise it tells the backend to
stop, again every ``stop_repeat_s`` while stale (a stop that got lost must not leave the robot
walking). It stops on :meth:`close`, which the relay calls from ``finally`` (normal exit, Ctrl-C,
SIGTERM, any exception). Every incident is logged with a wall-clock timestamp and kept in
:attr:`incidents`.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from types import FrameType
from typing import Any, TextIO

from sim_client.nav.loop import RobotState
from sim_client.relay.base import Backend, BackendFailed, PoseSource, RelayError

log = logging.getLogger("koopnav.relay")


@dataclass(frozen=True)
class Limits:
    """Symmetric-or-not bounds of the body-frame command (m/s, m/s, rad/s)."""

    vx: tuple[float, float] = (-0.3, 0.6)
    vy: tuple[float, float] = (-0.3, 0.3)
    wz: tuple[float, float] = (-0.8, 0.8)

    def clamp(self, cmd: tuple[float, float, float]) -> tuple[float, float, float]:
        """Clamp each component; a non-finite component makes the whole command zero."""
        if not all(math.isfinite(c) for c in cmd):
            return (0.0, 0.0, 0.0)
        return tuple(min(max(c, lo), hi)  # type: ignore[return-value]
                     for c, (lo, hi) in zip(cmd, (self.vx, self.vy, self.wz), strict=True))


class DryRunBackend:
    """Prints what it would send instead of sending (``--dry-run``)."""

    def __init__(self, out: TextIO, clock: Callable[[], float] = time.monotonic) -> None:
        self.out = out
        self.clock = clock
        self.t0 = clock()

    def send(self, vx: float, vy: float, wz: float, ttl: float) -> None:
        print(f"dry-run t={self.clock() - self.t0:7.3f} send vx={vx:+.3f} vy={vy:+.3f} "
              f"wz={wz:+.3f} ttl={ttl:.2f}", file=self.out, flush=True)

    def stop(self) -> None:
        print(f"dry-run t={self.clock() - self.t0:7.3f} stop", file=self.out, flush=True)

    def close(self) -> None:
        self.stop()


class Watchdog:
    """Adapts a pose source and a backend to the navigation loop, with the safety checks.

    ``clock``/``sleep`` are injectable so the unit tests run on a fake clock; ``guard=False``
    disables the thread (the tests then call :meth:`check` themselves).
    """

    def __init__(self, source: PoseSource, backend: Backend, limits: Limits | None = None,
                 deadline_s: float = 0.3, first_pose_timeout_s: float = 5.0,
                 check_period_s: float = 0.02, stop_repeat_s: float = 0.1,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, guard: bool = True) -> None:
        self.source = source
        self.backend = backend
        self.limits = limits or Limits()
        self.deadline_s = deadline_s
        self.first_pose_timeout_s = first_pose_timeout_s
        self.check_period_s = check_period_s
        self.stop_repeat_s = stop_repeat_s
        self.clock = clock
        self.sleep = sleep
        self.t0 = clock()
        self.wall0 = time.time()  # wall-clock time of t0, to timestamp the loop's incidents
        self.incidents: list[dict[str, Any]] = []
        self.sent: list[tuple[float, tuple[float, float, float]]] = []  # (t, clamped cmd)
        self._lock = threading.RLock()  # backend calls from the loop and the guard thread
        self._last_apply: float | None = None
        self._next_tick: float | None = None
        self._stale: str | None = None  # reason of the current stop, None while healthy
        self._last_stop = -math.inf
        self._closed = False
        self._stop_event = threading.Event()
        self._thread: threading.Thread | None = None
        if guard:
            self._thread = threading.Thread(target=self._guard, name="relay-watchdog",
                                            daemon=True)
            self._thread.start()

    # --- the loop's interfaces ------------------------------------------------------------------

    def read(self) -> RobotState:
        """The latest pose as the loop's state; waits for the first sample at start-up."""
        s = self.source.latest()
        waited = self.clock()
        while s is None:
            if self.clock() - waited > self.first_pose_timeout_s:
                raise RelayError(f"no pose received in {self.first_pose_timeout_s:.1f} s")
            self.sleep(0.01)
            s = self.source.latest()
        return RobotState(t=self.clock() - self.t0, px=s.px, py=s.py, yaw=s.yaw, vx=s.vx,
                          vy=s.vy, wz=s.wz, phase=s.phase)

    def apply(self, command: tuple[float, float, float], duration_s: float) -> None:
        """Clamp and send ``command`` (or stop when the pose is stale), then wait for the tick."""
        now = self.clock()
        cmd = self.limits.clamp(tuple(map(float, command)))  # type: ignore[arg-type]
        if cmd != tuple(map(float, command)):
            self.incident("clamped", f"command {tuple(round(c, 3) for c in command)} clamped "
                          f"to {tuple(round(c, 3) for c in cmd)}", level=logging.DEBUG)
        with self._lock:
            self._last_apply = now
            pose_reason = self._pose_stale(now)
            if pose_reason is None:
                # A zero command (the loop's answer to a failure) keeps the robot standing but
                # is no recovery; only a real command from a fresh plan ends the incident.
                if self._stale is not None and any(cmd):
                    self.incident("recovered", f"fresh plan and pose again after: {self._stale}",
                                  action="resume")
                    self._stale = None
                try:
                    self.backend.send(*cmd, ttl=self.deadline_s)
                except BackendFailed as exc:
                    self.incident("robot_error", f"giving up: {exc}")
                    self._safe_stop()
                    raise
                self.sent.append((now - self.t0, cmd))
            else:
                self._enter_stale(now, pose_reason)
        # Fixed schedule: the next tick is one period after the previous one, not after now,
        # so a slow request does not slow the loop (but a late loop does not burst either).
        tick = (self._next_tick if self._next_tick is not None else now) + duration_s
        self._next_tick = max(tick, self.clock())
        while True:
            left = self._next_tick - self.clock()
            if left <= 0:
                break
            self.sleep(min(left, self.check_period_s))

    # --- safety ---------------------------------------------------------------------------------

    def _pose_stale(self, now: float) -> str | None:
        s = self.source.latest()
        if s is None:
            return "no pose yet"
        age = now - s.stamp
        return f"pose is {age:.2f} s old (deadline {self.deadline_s:.2f} s)" \
            if age > self.deadline_s else None

    def _enter_stale(self, now: float, reason: str) -> None:
        if self._stale is None:
            self.incident("stale", reason)
            self._stale = reason
        if now - self._last_stop >= self.stop_repeat_s:
            self._safe_stop()
            self._last_stop = now

    def check(self) -> str | None:
        """One guard check; returns the stale reason (and has stopped the robot) or ``None``."""
        now = self.clock()
        with self._lock:
            if self._closed or self._last_apply is None:
                return None  # nothing was sent yet: the robot stands
            reason = None
            if now - self._last_apply > self.deadline_s:
                reason = (f"no planner answer for {now - self._last_apply:.2f} s "
                          f"(deadline {self.deadline_s:.2f} s)")
            else:
                reason = self._pose_stale(now)
            if reason is not None:
                self._enter_stale(now, reason)
            return reason

    def _guard(self) -> None:
        while not self._stop_event.wait(self.check_period_s):
            try:
                self.check()
            except Exception as exc:  # the guard must never die silently
                self.incident("watchdog_error", repr(exc))

    def _safe_stop(self) -> None:
        try:
            self.backend.stop()
        except Exception as exc:  # logged; the robot's ttl still applies
            log.error("backend stop failed: %r", exc)

    def incident(self, kind: str, message: str, action: str = "stop",
                 level: int = logging.WARNING) -> None:
        """Record and log an incident with wall-clock and relay time."""
        now = self.clock()
        entry = {"time": datetime.now(UTC).isoformat(timespec="milliseconds"),
                 "t": round(now - self.t0, 3), "kind": kind, "message": message,
                 "action": action}
        if level >= logging.WARNING:
            self.incidents.append(entry)
        log.log(level, "%s t=%.3f %s: %s -> %s", entry["time"], entry["t"], kind, message,
                action)

    def close(self, reason: str = "exit") -> None:
        """Stop the robot and the guard thread (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self.incident("shutdown", reason)
            self._safe_stop()
        self._stop_event.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(1.0)


@dataclass
class RunOutcome:
    """The outcome of a guarded run, set by its body (read by the final stop's reason)."""

    outcome: str


@contextmanager
def stopping_the_robot(wd: Watchdog, what: str, outcome: str) -> Iterator[RunOutcome]:
    """Run a body on the robot and stop the robot when it ends, however it ends.

    SIGINT/SIGTERM raise :class:`KeyboardInterrupt` inside the body
    (:func:`sigterm_as_interrupt`); a :class:`BackendFailed` (already logged, the robot already
    stopped by the watchdog) ends the body with outcome ``robot_error`` and is not re-raised;
    any other exception stops the robot with its reason logged first, then propagates. The
    final stop's reason is ``"<what> ended: <outcome>"`` (``wd.close`` is idempotent, so the
    first reason logged is the one the operator reads)."""
    state = RunOutcome(outcome)
    try:
        with sigterm_as_interrupt():
            yield state
    except BackendFailed:
        state.outcome = "robot_error"
    except KeyboardInterrupt as exc:
        wd.close(f"interrupted ({exc or 'SIGINT'})")
        raise
    except BaseException as exc:
        wd.close(f"exception: {exc!r}")
        raise
    finally:
        wd.close(f"{what} ended: {state.outcome}")


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Make SIGTERM raise :class:`KeyboardInterrupt` like SIGINT does, so one ``finally`` stops
    the robot on both (only possible in the main thread; elsewhere a no-op).

    SIGINT gets Python's own handler back too: a process started in the background by a
    non-interactive shell (``cmd &`` in a script, nohup) inherits SIGINT *ignored*, and Python
    then installs no KeyboardInterrupt for it, so the operator's Ctrl-C / ``kill -INT`` would
    be silently dropped while the robot walks on (seen in a backgrounded CI run)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    old = signal.signal(signal.SIGTERM, handler)
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
        signal.signal(signal.SIGINT, old_int)
