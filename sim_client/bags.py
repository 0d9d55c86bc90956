"""ROS 2 bags in MCAP storage, written with rosbags: robot logs and episode recordings.

Two kinds of file, both single ``.mcap`` files of standard ROS 2 message types (CDR), which
``POST /v1/logs`` ingests, ``ros2 bag`` plays, and Foxglove opens as they are:

* :func:`write_log` - one trajectory log in the service's columns (``koopnav-sim collect
  --format mcap``, the relay's logs): ``/odom`` ``nav_msgs/msg/Odometry`` (pose in ``odom``,
  body velocity in ``base_link``), ``/cmd_vel`` ``geometry_msgs/msg/TwistStamped`` and, when
  the log has one, ``/phase`` ``std_msgs/msg/Float64``.
* :func:`write_episode` - a navigation episode (``navigate``, ``bench-nav``, ``relay`` with
  ``--record``): everything of a log plus ``/tf`` (``map`` -> ``base_link``), the walls
  (``/walls``, ``visualization_msgs/msg/MarkerArray``), the footprint circles at each replan
  (``/footprint``), the A* path (``/plan``, ``nav_msgs/msg/Path``), the MPC's predicted
  trajectory at each replan (``/mpc/predicted``), the goal (``/goal``) and robot-wall contacts
  (``/contacts``, a sphere list of the robot's positions at contact ticks).

A shared leaf of ``sim_client`` (numpy and rosbags only) so that the relay may call it
(``tests/test_layers.py``).
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

#: topic -> message type of every topic these files may hold
TOPICS: dict[str, str] = {
    "/odom": "nav_msgs/msg/Odometry",
    "/cmd_vel": "geometry_msgs/msg/TwistStamped",
    "/phase": "std_msgs/msg/Float64",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/walls": "visualization_msgs/msg/MarkerArray",
    "/footprint": "visualization_msgs/msg/MarkerArray",
    "/plan": "nav_msgs/msg/Path",
    "/mpc/predicted": "nav_msgs/msg/Path",
    "/goal": "geometry_msgs/msg/PoseStamped",
    "/contacts": "visualization_msgs/msg/Marker",
}
WORLD, BODY, ODOM = "map", "base_link", "odom"
Floats = Sequence[float] | np.ndarray


@cache
def _store() -> Any:
    return get_typestore(Stores.ROS2_HUMBLE)


def _ns(t: float) -> int:
    return round(t * 1e9)


class _Msgs:
    """Constructors of the few message types used, from the rosbags type store."""

    def __init__(self) -> None:
        self.T = _store().types

    def stamp(self, t: float) -> Any:
        ns = _ns(t)
        return self.T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)

    def header(self, t: float, frame: str) -> Any:
        return self.T["std_msgs/msg/Header"](stamp=self.stamp(t), frame_id=frame)

    def vec(self, x: float, y: float, z: float) -> Any:
        return self.T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))

    def point(self, x: float, y: float, z: float = 0.0) -> Any:
        return self.T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z))

    def quat(self, yaw: float) -> Any:
        return self.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                      w=math.cos(yaw / 2))

    def pose(self, x: float, y: float, yaw: float, z: float = 0.0) -> Any:
        return self.T["geometry_msgs/msg/Pose"](position=self.point(x, y, z),
                                                orientation=self.quat(yaw))

    def twist(self, vx: float, vy: float, wz: float) -> Any:
        return self.T["geometry_msgs/msg/Twist"](linear=self.vec(vx, vy, 0.0),
                                                 angular=self.vec(0.0, 0.0, wz))

    def odometry(self, t: float, row: Floats, frame: str) -> Any:
        """``row`` = px, py, yaw, vx, vy, wz."""
        T = self.T
        px, py, yaw, vx, vy, wz = (float(v) for v in row)
        return T["nav_msgs/msg/Odometry"](
            header=self.header(t, frame), child_frame_id=BODY,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=self.pose(px, py, yaw),
                                                           covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=self.twist(vx, vy, wz),
                                                             covariance=np.zeros(36)))

    def cmd(self, t: float, c: Floats) -> Any:
        return self.T["geometry_msgs/msg/TwistStamped"](header=self.header(t, BODY),
                                                        twist=self.twist(*c))

    def phase(self, value: float) -> Any:
        return self.T["std_msgs/msg/Float64"](data=float(value))

    def tf(self, t: float, x: float, y: float, yaw: float) -> Any:
        T = self.T
        tr = T["geometry_msgs/msg/Transform"](translation=self.vec(x, y, 0.0),
                                              rotation=self.quat(yaw))
        return T["tf2_msgs/msg/TFMessage"](transforms=[T["geometry_msgs/msg/TransformStamped"](
            header=self.header(t, WORLD), child_frame_id=BODY, transform=tr)])

    def path(self, t: float, xy: Iterable[Sequence[float]]) -> Any:
        T = self.T
        poses = [T["geometry_msgs/msg/PoseStamped"](
            header=self.header(t, WORLD),
            pose=self.pose(p[0], p[1], p[2] if len(p) > 2 else 0.0)) for p in xy]
        return T["nav_msgs/msg/Path"](header=self.header(t, WORLD), poses=poses)

    def marker(self, t: float, ns: str, mid: int, kind: int, pose: Any, scale: Sequence[float],
               rgba: Sequence[float], points: Sequence[Any] = ()) -> Any:
        T = self.T
        m = T["visualization_msgs/msg/Marker"]
        return m(header=self.header(t, WORLD), ns=ns, id=mid, type=kind, action=m.ADD,
                 pose=pose, scale=self.vec(*scale),
                 color=T["std_msgs/msg/ColorRGBA"](r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
                 lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
                 frame_locked=False, points=list(points), colors=[], texture_resource="",
                 texture=T["sensor_msgs/msg/CompressedImage"](
                     header=self.header(t, WORLD), format="", data=np.zeros(0, np.uint8)),
                 uv_coordinates=[], text="", mesh_resource="",
                 mesh_file=T["visualization_msgs/msg/MeshFile"](filename="",
                                                                data=np.zeros(0, np.uint8)),
                 mesh_use_embedded_materials=False)

    def markers(self, items: list[Any]) -> Any:
        return self.T["visualization_msgs/msg/MarkerArray"](markers=items)


class _BagFile:
    """A rosbags writer of one single-file MCAP bag: written in a temporary bag directory
    (rosbags writes a directory with ``metadata.yaml``), the ``.mcap`` moved to ``path``."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._tmp = Path(tempfile.mkdtemp(prefix=".bag-", dir=self.path.parent))
        self._writer = Writer(self._tmp / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
        self._conns: dict[str, Any] = {}

    def __enter__(self) -> _BagFile:
        self._writer.open()
        return self

    def write(self, topic: str, t: float, msg: Any) -> None:
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._conns[topic] = self._writer.add_connection(
                topic, TOPICS[topic], typestore=_store())
        self._writer.write(conn, _ns(t), _store().serialize_cdr(msg, TOPICS[topic]))

    def __exit__(self, *exc: object) -> None:
        try:
            self._writer.close()
            if exc[0] is None:
                [mcap] = (self._tmp / "bag").glob("*.mcap")
                mcap.replace(self.path)  # same directory: atomic
        finally:
            shutil.rmtree(self._tmp, ignore_errors=True)


def _check_path(path: str | Path) -> Path:
    p = Path(path)
    if p.suffix != ".mcap":
        raise ValueError(f"{p}: a bag file's name must end in .mcap")
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def write_log(path: str | Path, cols: Mapping[str, Any]) -> Path:
    """One log (the service's columns: t, px, py, yaw, vx, vy, wz, cmd_vx, cmd_vy, cmd_wz and
    optionally phase; 1-D arrays of one length) as a single-file MCAP bag at ``path``."""
    p = _check_path(path)
    m = _Msgs()
    t = np.asarray(cols["t"], float)
    state = np.column_stack([np.asarray(cols[k], float)
                             for k in ("px", "py", "yaw", "vx", "vy", "wz")])
    cmd = np.column_stack([np.asarray(cols[k], float) for k in ("cmd_vx", "cmd_vy", "cmd_wz")])
    phase = np.asarray(cols["phase"], float) if "phase" in cols else None
    with _BagFile(p) as bag:
        for i, ti in enumerate(t):
            bag.write("/odom", ti, m.odometry(ti, state[i], ODOM))
            bag.write("/cmd_vel", ti, m.cmd(ti, cmd[i]))
            if phase is not None:
                bag.write("/phase", ti, m.phase(phase[i]))
    return p


# --- episode recordings -------------------------------------------------------------------------


@dataclass
class EpisodeTrace:
    """What an episode recording shows, in robot time (s).

    Attributes:
        obstacles: the walls, in the MPC API's JSON shape (circle, box, polygon, segment).
        footprint: the footprint circles ``{"offset": [dx, dy], "radius": r}`` (body frame).
        goal: (x, y) in the world frame.
        states: one row per state sample: t, px, py, yaw, vx, vy, wz, phase (NaN: unknown),
            cmd_vx, cmd_vy, cmd_wz (the command in force from then on), contacts (count).
        plans: one entry per replan: ``{"t", "waypoints": [[x, y], ...], "predicted": [[x, y,
            yaw], ...]}`` (the session step's answer).
        wall_height: drawn height of the walls (m).
    """

    obstacles: list[dict[str, Any]]
    footprint: list[dict[str, Any]]
    goal: tuple[float, float]
    states: np.ndarray
    plans: list[dict[str, Any]] = field(default_factory=list)
    wall_height: float = 1.2


STATE_FIELDS = ("t", "px", "py", "yaw", "vx", "vy", "wz", "phase", "cmd_vx", "cmd_vy", "cmd_wz",
                "contacts")


def loop_trace(trace: Sequence[Sequence[float]], plans: list[dict[str, Any]],
               obstacles: list[dict[str, Any]], footprint: list[dict[str, Any]],
               goal: tuple[float, float], wall_height: float = 1.2) -> EpisodeTrace:
    """An :class:`EpisodeTrace` from the navigation loop's own record (``Episode.trace``: one
    row per replanning pass, no contact sensing; ``Episode.plans``), e.g. for the relay."""
    rows = np.asarray(trace, dtype=float).reshape(-1, len(STATE_FIELDS) - 1)
    states = np.column_stack([rows, np.zeros(len(rows))])  # contacts: unknown on a robot
    return EpisodeTrace(obstacles=obstacles, footprint=footprint, goal=goal, states=states,
                        plans=plans, wall_height=wall_height)
_WALL_RGBA = (0.55, 0.55, 0.6, 0.9)
_FOOT_RGBA = (0.1, 0.5, 0.9, 0.5)


def _wall_markers(m: _Msgs, t: float, obstacles: list[dict[str, Any]], height: float
                  ) -> list[Any]:
    """One marker per obstacle: cylinder (circle), cube (box), line strips (polygon, segment)."""
    M = m.T["visualization_msgs/msg/Marker"]
    out = []
    for i, ob in enumerate(obstacles):
        kind = ob["type"]
        if kind == "circle":
            c, r = ob["center"], float(ob["radius"])
            out.append(m.marker(t, "walls", i, M.CYLINDER, m.pose(c[0], c[1], 0.0, height / 2),
                                (2 * r, 2 * r, height), _WALL_RGBA))
        elif kind == "box":
            c, s = ob["center"], ob["size"]
            out.append(m.marker(t, "walls", i, M.CUBE,
                                m.pose(c[0], c[1], float(ob.get("yaw", 0.0)), height / 2),
                                (s[0], s[1], height), _WALL_RGBA))
        else:
            pts = ob["vertices"] + ob["vertices"][:1] if kind == "polygon" else [ob["a"], ob["b"]]
            out.append(m.marker(t, "walls", i, M.LINE_STRIP, m.pose(0.0, 0.0, 0.0), (0.03, 0, 0),
                                _WALL_RGBA, [m.point(p[0], p[1], height / 2) for p in pts]))
    return out


def _footprint_markers(m: _Msgs, t: float, footprint: list[dict[str, Any]], x: float, y: float,
                       yaw: float) -> list[Any]:
    M = m.T["visualization_msgs/msg/Marker"]
    c, s = math.cos(yaw), math.sin(yaw)
    out = []
    for i, circ in enumerate(footprint):
        dx, dy = (float(v) for v in circ.get("offset", (0.0, 0.0)))
        r = float(circ["radius"])
        out.append(m.marker(t, "footprint", i, M.CYLINDER,
                            m.pose(x + c * dx - s * dy, y + s * dx + c * dy, yaw, 0.01),
                            (2 * r, 2 * r, 0.02), _FOOT_RGBA))
    return out


def write_episode(path: str | Path, trace: EpisodeTrace) -> Path:
    """An episode recording (see the module docstring) as a single-file MCAP bag at ``path``;
    messages in time order, the walls and goal at the first state's time."""
    p = _check_path(path)
    m = _Msgs()
    st = np.asarray(trace.states, float).reshape(-1, len(STATE_FIELDS))
    if not len(st):
        raise ValueError("an episode recording needs at least one state")
    t0 = float(st[0, 0])
    M = m.T["visualization_msgs/msg/Marker"]
    events: list[tuple[float, int, str, Any]] = [
        (t0, 0, "/walls", m.markers(_wall_markers(m, t0, trace.obstacles, trace.wall_height))),
        (t0, 0, "/goal", m.T["geometry_msgs/msg/PoseStamped"](
            header=m.header(t0, WORLD), pose=m.pose(trace.goal[0], trace.goal[1], 0.0)))]
    contacts: list[Any] = []
    for k, row in enumerate(st):
        t = float(row[0])
        x, y, yaw = row[1], row[2], row[3]
        events += [(t, 1, "/odom", m.odometry(t, row[1:7], WORLD)),
                   (t, 1, "/tf", m.tf(t, x, y, yaw)),
                   (t, 1, "/cmd_vel", m.cmd(t, row[8:11]))]
        if math.isfinite(row[7]):
            events.append((t, 1, "/phase", m.phase(row[7])))
        if row[11] > 0 and (not contacts or k == 0 or st[k - 1, 11] <= 0 or k % 5 == 0):
            contacts.append(m.point(x, y, 0.3))
            events.append((t, 1, "/contacts", m.marker(t, "contacts", 0, M.SPHERE_LIST,
                                                       m.pose(0.0, 0.0, 0.0), (0.06, 0.06, 0.06),
                                                       (0.9, 0.1, 0.1, 1.0), list(contacts))))
    times = st[:, 0]
    last_wp: list[Any] | None = None
    for plan in trace.plans:
        t = float(plan["t"])
        i = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(st) - 1))
        events.append((t, 2, "/footprint", m.markers(
            _footprint_markers(m, t, trace.footprint, st[i, 1], st[i, 2], st[i, 3]))))
        if plan.get("predicted"):
            events.append((t, 2, "/mpc/predicted", m.path(t, plan["predicted"])))
        wp = plan.get("waypoints")
        if wp and wp != last_wp:
            events.append((t, 2, "/plan", m.path(t, wp)))
            last_wp = wp
    events.sort(key=lambda e: (e[0], e[1]))
    with _BagFile(p) as bag:
        for t, _, topic, msg in events:
            bag.write(topic, t, msg)
    return p
