"""Which library reads robot logs out of ROS 2 bags: rosbags, or mcap + mcap-ros2-support.

Both need no ROS installation. One bag of ``--duration`` seconds holds a ``nav_msgs/Odometry``
topic and a ``geometry_msgs/TwistStamped`` command topic at ``--rate`` Hz each (what a G1 log
is); it is written by rosbags in both ROS 2 storage formats (MCAP and sqlite3). Each reader
turns the two topics into the arrays koopnav needs (t, px, py, yaw, vx, vy, wz; t, cmd), as
``service/bags.py`` does. Reported per reader: wall time (best of ``--repeats``), messages per
second, peak Python memory (tracemalloc), and the installed size of the library with the
dependencies it brings beyond numpy.

Usage: python benchmarks/bench_bag_readers.py [--out bench-results/bag_readers.json]
       [--duration 600] [--rate 50] [--repeats 3]
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import math
import shutil
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ODOM, CMD = "/odom", "/cmd_vel"


def write_bag(path: Path, storage: str, duration: float, rate: float) -> Path:
    """A bag with ODOM and CMD at ``rate`` Hz; returns its storage file (.mcap / .db3)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    n = int(duration * rate)
    with Writer(path, version=9, storage_plugin=plugin) as w:
        co = w.add_connection(ODOM, "nav_msgs/msg/Odometry", typestore=ts)
        cc = w.add_connection(CMD, "geometry_msgs/msg/TwistStamped", typestore=ts)
        for i in range(n):
            ns = 10**9 + round(i * 1e9 / rate)
            stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            yaw = 0.1 * i / rate
            v3 = T["geometry_msgs/msg/Vector3"]
            twist = T["geometry_msgs/msg/Twist"](linear=v3(x=0.5, y=0.0, z=0.0),
                                                 angular=v3(x=0.0, y=0.0, z=0.1))
            odom = T["nav_msgs/msg/Odometry"](
                header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="odom"),
                child_frame_id="pelvis",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=i * 0.01, y=0.0, z=0.75),
                        orientation=T["geometry_msgs/msg/Quaternion"](
                            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))),
                    covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist,
                                                                 covariance=np.zeros(36)))
            w.write(co, ns, ts.serialize_cdr(odom, "nav_msgs/msg/Odometry"))
            cmd = T["geometry_msgs/msg/TwistStamped"](
                header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="pelvis"), twist=twist)
            w.write(cc, ns, ts.serialize_cdr(cmd, "geometry_msgs/msg/TwistStamped"))
    return next(path.glob("*.mcap" if storage == "mcap" else "*.db3"))


def _arrays(odom: list[tuple[float, ...]], cmd: list[tuple[float, ...]]
            ) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(odom), np.asarray(cmd)


def _yaw(q: Any) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def _odom_row(t: float, m: Any) -> tuple[float, ...]:
    p, tw = m.pose.pose, m.twist.twist
    return (t, p.position.x, p.position.y, _yaw(p.orientation), tw.linear.x, tw.linear.y,
            tw.angular.z)


def _cmd_row(t: float, m: Any) -> tuple[float, ...]:
    tw = m.twist
    return (t, tw.linear.x, tw.linear.y, tw.angular.z)


def read_rosbags(path: Path) -> tuple[np.ndarray, np.ndarray]:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    odom: list[tuple[float, ...]] = []
    cmd: list[tuple[float, ...]] = []
    with Reader(path) as r:
        conns = [c for c in r.connections if c.topic in (ODOM, CMD)]
        for c, ns, raw in r.messages(connections=conns):
            m = ts.deserialize_cdr(raw, c.msgtype)
            (odom if c.topic == ODOM else cmd).append(
                (_odom_row if c.topic == ODOM else _cmd_row)(ns * 1e-9, m))
    return _arrays(odom, cmd)


def read_mcap(path: Path) -> tuple[np.ndarray, np.ndarray]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    odom: list[tuple[float, ...]] = []
    cmd: list[tuple[float, ...]] = []
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, m in reader.iter_decoded_messages(topics=[ODOM, CMD]):
            t = message.log_time * 1e-9
            if channel.topic == ODOM:
                odom.append(_odom_row(t, m))
            else:
                cmd.append(_cmd_row(t, m))
    return _arrays(odom, cmd)


def installed_mib(dists: list[str]) -> float:
    """Installed size of these distributions (their RECORD files), MiB."""
    total = 0
    for name in dists:
        for f in importlib.metadata.distribution(name).files or []:
            p = Path(str(f.locate()))
            if p.is_file():
                total += p.stat().st_size
    return total / 2**20


def _deps(name: str) -> list[str]:
    """The distribution and its requirements (one level; numpy excluded: koopnav has it)."""
    reqs = importlib.metadata.requires(name) or []
    out = [name]
    for r in reqs:
        if "extra ==" in r:
            continue
        dep = r.split(";")[0].split("[")[0]
        for sep in "<>=!~ (":
            dep = dep.split(sep)[0]
        if dep and dep.lower() != "numpy" and dep not in out:
            out.append(dep)
    return out


def measure(fn: Callable[[Path], tuple[np.ndarray, np.ndarray]], path: Path, repeats: int
            ) -> dict[str, Any]:
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        odom, cmd = fn(path)
        best = min(best, time.perf_counter() - t0)
    tracemalloc.start()
    fn(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    n = len(odom) + len(cmd)
    return {"seconds": best, "messages": n, "messages_per_s": n / best,
            "peak_mib": peak / 2**20, "odom_rows": len(odom), "checksum": float(odom[:, 1:].sum())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default="bench-results/bag_readers.json")
    p.add_argument("--duration", type=float, default=600.0, help="seconds of log in the bag")
    p.add_argument("--rate", type=float, default=50.0, help="Hz of each topic")
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bag-bench-"))
    try:
        mcap_file = write_bag(tmp / "mcap", "mcap", a.duration, a.rate)
        db3_file = write_bag(tmp / "sqlite3", "sqlite3", a.duration, a.rate)
        runs = {
            "rosbags, MCAP storage": measure(read_rosbags, mcap_file, a.repeats),
            "rosbags, sqlite3 storage": measure(read_rosbags, db3_file, a.repeats),
            "mcap + mcap-ros2-support, MCAP storage": measure(read_mcap, mcap_file, a.repeats),
        }
        sizes: dict[str, dict[str, Any]] = {"rosbags": {"dists": _deps("rosbags")},
                 "mcap + mcap-ros2-support": {"dists": sorted({*_deps("mcap"),
                                                              *_deps("mcap-ros2-support")})}}
        for s in sizes.values():
            s["installed_mib"] = installed_mib(s["dists"])
        out = {"duration_s": a.duration, "rate_hz": a.rate,
               "file_mib": {"mcap": mcap_file.stat().st_size / 2**20,
                            "sqlite3": db3_file.stat().st_size / 2**20},
               "readers": runs, "install": sizes,
               "versions": {d: importlib.metadata.version(d)
                            for d in ("rosbags", "mcap", "mcap-ros2-support")},
               "sqlite3_storage": {"rosbags": True, "mcap + mcap-ros2-support": False}}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1) + "\n")
    for name, r in runs.items():
        print(f"{name:42s} {r['seconds']:7.3f} s  {r['messages_per_s']:9.0f} msg/s  "
              f"peak {r['peak_mib']:6.1f} MiB")
    for name, s in sizes.items():
        print(f"{name:42s} installed {s['installed_mib']:.1f} MiB ({', '.join(s['dists'])})")


if __name__ == "__main__":
    main()
