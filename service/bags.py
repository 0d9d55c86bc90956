"""ROS 2 bags (MCAP or sqlite3 storage) -> one validated :class:`Trajectory`.

A robot log recorded with ``ros2 bag record`` holds, on separate topics:

* pose and body velocity: ``nav_msgs/msg/Odometry`` (``pose.pose`` in the world/odom frame,
  ``twist.twist`` in the child (body) frame, REP 105);
* the velocity command: ``geometry_msgs/msg/Twist`` or ``geometry_msgs/msg/TwistStamped``
  (body frame);
* optionally the gait phase in [0, 1): ``std_msgs/msg/Float32`` or ``Float64``.

:func:`parse_bag` reads them with `rosbags <https://gitlab.com/ternaris/rosbags>`_ (pure
Python, no ROS installation; chosen over ``mcap`` + ``mcap-ros2-support`` by measurement: it
reads both storage formats, decodes 3.2x faster and installs smaller; see
``benchmarks/bench_bag_readers.py`` and the README's dependency section) and resamples them onto
one fixed-rate grid, then hands the columns to the same validation as a CSV or NPZ upload
(:func:`service.logs.validate_columns`). Times are the bag's receive timestamps, one clock for
every topic (a plain ``Twist`` has no header stamp to prefer).

Resampling on the grid t_k = t_0 + k / rate (rate: ``rate_hz``, default the odometry's own
median rate) over the span where odometry and commands both exist:

* px, py, yaw (unwrapped first), vx, vy, wz: linear interpolation between odometry samples;
  a gap longer than :data:`MAX_GAP_PERIODS` odometry periods is refused (interpolating across
  a dropout would invent motion), naming the time;
* commands: zero-order hold (the last command received at or before t_k), which is what the
  robot's controller does with a command topic;
* phase: linear interpolation of the unwrapped clock, taken mod 1.

Before rosbags reads anything, :mod:`service.bag_guard` checks the file's declared sizes and
counts (and, for MCAP, inflates each chunk with an output bound) against :class:`BagLimits`, so
a hostile upload is refused with a 422 naming the problem instead of allocating what it declares.

Service-state layer: it does file I/O (rosbags reads from a path, so the bytes go to a private
temporary directory that is removed afterwards) but imports neither fastapi nor pydantic.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from service.arrays import FloatArray
from service.bag_guard import BagCensus, BagLimits, check_mcap, check_sqlite3
from service.errors import LogFormatError
from service.koopman.trajectory import Trajectory
from service.logs import validate_columns

MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"

ODOMETRY_TYPES = ("nav_msgs/msg/Odometry",)
COMMAND_TYPES = ("geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped")
PHASE_TYPES = ("std_msgs/msg/Float32", "std_msgs/msg/Float64")
#: an odometry gap longer than this many median odometry periods is refused
MAX_GAP_PERIODS = 3.0


@dataclass(frozen=True)
class BagTopics:
    """Which topics of a bag hold what; ``None`` = the only topic of the right type.

    Attributes:
        odom: ``nav_msgs/msg/Odometry`` topic (pose + body velocity).
        cmd: ``Twist`` / ``TwistStamped`` command topic.
        phase: ``Float32`` / ``Float64`` gait-phase topic; ``None`` = none unless the bag has
            exactly one topic named ``*phase*`` of those types.
        rate_hz: resampling rate; ``None`` = the odometry's median rate.
    """

    odom: str | None = None
    cmd: str | None = None
    phase: str | None = None
    rate_hz: float | None = None


def bag_storage(data: bytes) -> str | None:
    """``"mcap"`` or ``"sqlite3"`` when ``data`` starts like a ROS 2 bag file, else None."""
    if data.startswith(MCAP_MAGIC):
        return "mcap"
    if data.startswith(SQLITE_MAGIC):
        return "sqlite3"
    return None


def parse_bag(data: bytes, topics: BagTopics, limits: BagLimits) -> Trajectory:
    """Read one bag file's odometry, command and phase topics into a validated trajectory.

    Raises:
        LogFormatError: unreadable bag, or one over ``limits`` (``field="file"``), a
            missing/ambiguous/wrong-typed topic (``field="odom_topic"`` / ``"cmd_topic"`` /
            ``"phase_topic"``, the message lists the bag's topics), more messages on a topic
            than ``limits.max_samples``, an odometry gap, too many samples, or any CSV
            validation failure.
    """
    storage = bag_storage(data)
    if storage is None:
        raise LogFormatError("not a ROS 2 bag file (expected MCAP or sqlite3 storage)",
                             field="file")
    if topics.rate_hz is not None and not (math.isfinite(topics.rate_hz)
                                           and 0 < topics.rate_hz <= 10_000):
        raise LogFormatError("rate_hz must be in (0, 10000]", field="rate_hz")
    census = check_mcap(data, limits) if storage == "mcap" else None
    with tempfile.TemporaryDirectory(prefix="koopnav-bag-") as tmp:
        path = Path(tmp) / ("log.mcap" if storage == "mcap" else "log.db3")
        path.write_bytes(data)
        if census is None:
            census = check_sqlite3(path, limits)
        streams = _read(path, topics, census, limits.max_samples)
    return _resample(streams, topics.rate_hz, limits.max_samples)


# --------------------------------------------------------------------------- reading


@dataclass
class _Streams:
    odom: FloatArray  # (N, 7) t, px, py, yaw, vx, vy, wz
    cmd: FloatArray  # (M, 4) t, vx, vy, wz
    phase: FloatArray | None  # (P, 2) t, phase


@cache
def _typestore() -> Any:
    return get_typestore(Stores.ROS2_HUMBLE)


def _read(path: Path, topics: BagTopics, census: BagCensus, max_samples: int) -> _Streams:
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:
        # rosbags raises its own ReaderError, but also sqlite/yaml/KeyError on broken files.
        raise LogFormatError(f"unreadable ROS 2 bag: {str(exc)[:200]}", field="file") from None
    try:
        conns = {c.topic: c for c in reader.connections}
        listing = ", ".join(f"{t} ({c.msgtype})" for t, c in sorted(conns.items())) or "none"
        odom = _pick(conns, topics.odom, ODOMETRY_TYPES, "odom_topic", listing)
        cmd = _pick(conns, topics.cmd, COMMAND_TYPES, "cmd_topic", listing)
        phase = _pick_phase(conns, topics.phase, listing)
        chosen = [c for c in (odom, cmd, phase) if c is not None]
        # Each message becomes one row: refuse before decoding anything. The counts are the
        # guard's, counted in the file (rosbags' msgcount is what the bag declares).
        counts = {c.topic: census.messages.get(c.topic, 0) for c in chosen}
        for c, field in ((odom, "odom_topic"), (cmd, "cmd_topic"), (phase, "phase_topic")):
            if c is not None and counts[c.topic] > max_samples:
                raise LogFormatError(
                    f"topic {c.topic} has {counts[c.topic]} messages; at most {max_samples} "
                    "samples are accepted", field=field)
        store = _typestore()
        width = {odom.topic: 7, cmd.topic: 4, **({phase.topic: 2} if phase is not None else {})}
        rows = {t: np.empty((counts[t], w)) for t, w in width.items()}
        filled = dict.fromkeys(rows, 0)
        try:
            for c, ns, raw in reader.messages(connections=chosen):
                k = filled[c.topic]
                if k == len(rows[c.topic]):  # more than counted: the file changed under us
                    raise LogFormatError(f"topic {c.topic} holds more messages than counted",
                                         field="file")
                msg = store.deserialize_cdr(raw, c.msgtype)
                t = ns * 1e-9
                if c is odom:
                    rows[c.topic][k] = _odom_row(t, msg)
                elif c is cmd:
                    tw = msg.twist if c.msgtype.endswith("Stamped") else msg
                    rows[c.topic][k] = (t, tw.linear.x, tw.linear.y, tw.angular.z)
                else:
                    rows[c.topic][k] = (t, float(msg.data))
                filled[c.topic] = k + 1
        except LogFormatError:
            raise
        except Exception as exc:
            raise LogFormatError(f"undecodable message in the bag: {str(exc)[:200]}",
                                 field="file") from None
    finally:
        reader.close()
    rows = {t: r[:filled[t]] for t, r in rows.items()}
    return _Streams(odom=_table(rows[odom.topic], 7, "odom_topic", odom.topic),
                    cmd=_table(rows[cmd.topic], 4, "cmd_topic", cmd.topic),
                    phase=_table(rows[phase.topic], 2, "phase_topic", phase.topic)
                    if phase is not None else None)


def _pick(conns: dict[str, Any], name: str | None, types: tuple[str, ...], field: str,
          listing: str) -> Any:
    """The connection of topic ``name`` (checked to have one of ``types``), or the only one of
    those types when ``name`` is None."""
    if name is not None:
        c = conns.get(name)
        if c is None:
            raise LogFormatError(f"the bag has no topic {name!r}; its topics: {listing}",
                                 field=field)
        if c.msgtype not in types:
            raise LogFormatError(f"topic {name!r} is {c.msgtype}; expected {' or '.join(types)}",
                                 field=field)
        return c
    found = [c for c in conns.values() if c.msgtype in types]
    if len(found) != 1:
        what = "no" if not found else f"{len(found)}"
        raise LogFormatError(
            f"the bag has {what} {' / '.join(types)} topics; name the one to use with "
            f"{field} (its topics: {listing})", field=field)
    return found[0]


def _pick_phase(conns: dict[str, Any], name: str | None, listing: str) -> Any:
    if name is not None:
        return _pick(conns, name, PHASE_TYPES, "phase_topic", listing)
    found = [c for c in conns.values() if c.msgtype in PHASE_TYPES and "phase" in c.topic]
    return found[0] if len(found) == 1 else None


def _odom_row(t: float, msg: Any) -> tuple[float, ...]:
    """(t, px, py, yaw, vx, vy, wz); yaw of the quaternion's rotation about z (ZYX Euler)."""
    p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return (t, p.x, p.y, yaw, tw.linear.x, tw.linear.y, tw.angular.z)


def _table(arr: FloatArray, width: int, field: str, topic: str) -> FloatArray:
    """The rows of one topic (``width`` columns, time first), sorted by time and checked."""
    arr = arr.reshape(-1, width)
    if arr.shape[0] < 2:
        raise LogFormatError(f"topic {topic} has {arr.shape[0]} messages; at least 2 are needed",
                             field=field)
    arr = arr[np.argsort(arr[:, 0], kind="stable")]
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        raise LogFormatError(
            f"non-finite value in topic {topic} at t={arr[bad[0], 0]:.3f} s", field=field)
    return arr


# --------------------------------------------------------------------------- resampling


def _resample(s: _Streams, rate_hz: float | None, max_samples: int) -> Trajectory:
    t_odom = s.odom[:, 0]
    keep = np.concatenate([[True], np.diff(t_odom) > 0])  # duplicate stamps add nothing
    odom, t_odom = s.odom[keep], t_odom[keep]
    period = float(np.median(np.diff(t_odom)))
    rate = rate_hz if rate_hz is not None else round(1.0 / period, 1)
    gaps = np.flatnonzero(np.diff(t_odom) > MAX_GAP_PERIODS * period)
    t0, t1 = max(t_odom[0], s.cmd[0, 0]), t_odom[-1]
    if s.phase is not None:
        t0 = max(t0, s.phase[0, 0])
    # a gap before the first command is harmless: the grid starts after it
    gaps = gaps[t_odom[gaps + 1] > t0]
    if gaps.size:
        g = int(gaps[0])
        raise LogFormatError(
            f"odometry has a {t_odom[g + 1] - t_odom[g]:.3f} s gap at t={t_odom[g] - t0:.3f} s "
            f"(more than {MAX_GAP_PERIODS:g} periods of {period:.4g} s): the log must have a "
            "fixed rate; cut the bag there", field="odom_topic")
    n = math.floor((t1 - t0) * rate + 1e-9) + 1
    if t1 <= t0 or n < 2:
        raise LogFormatError("odometry and commands overlap for less than two samples",
                             field="cmd_topic")
    if n > max_samples:
        raise LogFormatError(f"the log resampled at {rate:g} Hz has {n} samples; at most "
                             f"{max_samples} are accepted", field="file")
    grid = t0 + np.arange(n) / rate
    cols: dict[str, FloatArray] = {"t": grid - t0}
    yaw = np.unwrap(odom[:, 3])
    for name, series in zip(("px", "py", "yaw", "vx", "vy", "wz"),
                            (odom[:, 1], odom[:, 2], yaw, odom[:, 4], odom[:, 5], odom[:, 6]),
                            strict=True):
        cols[name] = np.interp(grid, t_odom, series)
    # >= 0: the grid starts at cmd[0]; a command stamped within 1 us after a grid time counts as
    # in force then (the grid's float sums and the bag's nanoseconds differ by rounding)
    held = np.searchsorted(s.cmd[:, 0], grid + 1e-6, side="right") - 1
    for i, name in enumerate(("cmd_vx", "cmd_vy", "cmd_wz")):
        cols[name] = s.cmd[held, i + 1]
    if s.phase is not None:
        raw = s.phase[:, 1]
        # a Float32 topic rounds 0.99999997 up to 1.0: that is the wrap, not bad data
        raw = np.where((raw >= 1.0) & (raw <= 1.0 + 1e-6), 0.0, raw)
        bad = np.flatnonzero((raw < 0.0) | (raw >= 1.0))
        if bad.size:
            raise LogFormatError(f"phase {raw[bad[0]]!r} at t={s.phase[bad[0], 0] - t0:.3f} s "
                                 "is outside [0, 1)", field="phase_topic")
        clock = np.unwrap(2.0 * np.pi * s.phase[:, 1]) / (2.0 * np.pi)
        ph = np.mod(np.interp(grid, s.phase[:, 0], clock), 1.0)
        cols["phase"] = np.where(ph >= 1.0, 0.0, ph)  # mod of a tiny negative rounds to 1.0
    return validate_columns(cols, max_samples)
