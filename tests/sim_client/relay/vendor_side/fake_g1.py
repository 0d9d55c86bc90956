"""A fake G1 built on Unitree's own classes (vendor venv: Python 3.10, unitree-sdk2 1.0.1 on
cyclonedds 0.10.2, the Cyclone the robot's services run).

``python fake_g1.py --domain D --log FILE [--service sport] [--fsm 500] [--error-code C
--error-after K]``:

* the loco RPC is the SDK's ``rpc.server.Server`` named ``--service`` (its ``ServerStub``
  reads ``rt/api/<service>/request`` and answers on ``.../response``), with handlers for 7001
  GetFsmId, 7002 GetFsmMode, 7101 SetFsmId and 7105 SetVelocity (honouring ``duration``, and
  moving only in a walking FSM id, like the robot); with ``--error-code`` every SetVelocity
  after the first ``--error-after`` is answered with that code and ignored;
* odometry is the SDK's ``core.channel.ChannelPublisher`` of its ``SportModeState_`` on
  ``rt/odommodestate`` at 50 Hz: the commanded body velocity through a first-order lag
  (``--lag`` 0.15 s) integrated at 100 Hz, world-frame ``velocity``, yaw in
  ``imu_state.rpy[2]``;
* the DDS domain is the SDK's ``ChannelFactoryInitialize(D, "lo")`` with its configuration
  template replaced by a loopback-only one (unicast discovery on 127.0.0.1: nothing leaves the
  machine).

Every decoded request is appended to ``--log`` as one JSON line (``time.monotonic()``, the api,
the request id, the decoded parameters); a request whose parameters do not decode is logged as
``bad_request``. ``ready`` is printed once the server runs; SIGTERM ends it with exit 0 and a
last ``{"event": "exit", ...}`` line (so the test knows it survived to the end).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[4]))  # the repository root

from tests.sim_client.relay.vendor_side.sdk import load

LOOPBACK = """<?xml version="1.0" encoding="UTF-8" ?>
<CycloneDDS><Domain Id="any">
  <General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>
    <AllowMulticast>false</AllowMulticast></General>
  <Discovery><Peers><Peer address="127.0.0.1"/></Peers><ParticipantIndex>auto</ParticipantIndex>
    <MaxAutoParticipantIndex>30</MaxAutoParticipantIndex></Discovery>
</Domain></CycloneDDS>"""  # $__IF_NAME__$ (the SDK's placeholder) deliberately unused
WALKING = (500, 501, 801)


class Robot:
    """The fake robot's state, shared by the RPC handlers (server thread) and the loop."""

    def __init__(self, args: argparse.Namespace, log: Any) -> None:
        self.lock = threading.Lock()
        self.log = log
        self.fsm = args.fsm
        self.error_code = args.error_code
        self.error_after = args.error_after
        self.velocity_requests = 0
        self.target = [0.0, 0.0, 0.0]
        self.until = 0.0

    def event(self, **kw: Any) -> None:
        with self.lock:
            self.log.write(json.dumps({"t": time.monotonic(), **kw}) + "\n")

    # --- handlers: parameter (JSON text) -> (code, data) ---------------------------------

    def get_fsm_id(self, parameter: str) -> tuple[int, str]:
        self.event(api=7001)
        return 0, json.dumps({"data": self.fsm})

    def get_fsm_mode(self, parameter: str) -> tuple[int, str]:
        self.event(api=7002)
        return 0, json.dumps({"data": 0})

    def set_fsm_id(self, parameter: str) -> tuple[int, str]:
        fsm = int(json.loads(parameter)["data"])
        self.event(api=7101, fsm=fsm)
        self.fsm = fsm
        return 0, ""

    def set_velocity(self, parameter: str) -> tuple[int, str]:
        try:
            p = json.loads(parameter)
            v = [float(c) for c in p["velocity"]]
            d = float(p.get("duration", 1.0))
            assert len(v) == 3 and math.isfinite(d)
        except (ValueError, KeyError, TypeError, AssertionError) as exc:
            self.event(event="bad_request", api=7105, parameter=parameter, error=repr(exc))
            return 3204, ""
        with self.lock:
            self.velocity_requests += 1
            n = self.velocity_requests
        if self.error_code and n > self.error_after:
            self.event(api=7105, v=v, d=d, answered=self.error_code)
            return self.error_code, ""
        self.event(api=7105, v=v, d=d, fsm=self.fsm)
        with self.lock:
            was_moving = any(self.target)
            self.target = v if self.fsm in WALKING else [0.0, 0.0, 0.0]
            self.until = time.monotonic() + d
        if was_moving and not any(v):
            self.event(event="stopped", why="request")
        return 0, ""


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--log", required=True)
    ap.add_argument("--service", default="sport")
    ap.add_argument("--fsm", type=int, default=500)
    ap.add_argument("--error-code", type=int, default=0)
    ap.add_argument("--error-after", type=int, default=0)
    ap.add_argument("--lag", type=float, default=0.15)
    ap.add_argument("--start", default="0.5,1.5,0.0", help="x,y,yaw")
    ap.add_argument("--seconds", type=float, default=120.0, help="ends by itself after this")
    a = ap.parse_args()

    channel = load("core.channel")
    channel.ChannelConfigHasInterface = LOOPBACK
    channel.ChannelFactoryInitialize(a.domain, "lo")
    server_mod = load("rpc.server")
    go = load("idl.unitree_go.msg.dds_")
    default = load("idl.default")

    logf = open(a.log, "a", buffering=1)  # noqa: SIM115 - lives as long as the process
    robot = Robot(a, logf)
    server = server_mod.Server(a.service)
    for api, handler in ((7001, robot.get_fsm_id), (7002, robot.get_fsm_mode),
                         (7101, robot.set_fsm_id), (7105, robot.set_velocity)):
        server._RegistHandler(api, handler, False)  # what the SDK's own servers call
    server.Start(False)
    odom = channel.ChannelPublisher("rt/odommodestate", go.SportModeState_)
    odom.Init()

    stopping = threading.Event()

    def term(signum: int, frame: object) -> None:
        # only a flag: the handler runs in the main thread, which may hold robot.lock (a plain
        # Lock) at that moment, so logging from here could deadlock the process
        stopping.set()

    signal.signal(signal.SIGTERM, term)
    x, y, yaw = map(float, a.start.split(","))
    v = [0.0, 0.0, 0.0]
    dt = 0.01
    t_end = time.monotonic() + a.seconds
    last = time.monotonic()
    tick = 0
    print("ready", flush=True)
    while time.monotonic() < t_end and not stopping.is_set():
        now = time.monotonic()
        with robot.lock:
            if any(robot.target) and now >= robot.until:
                robot.target = [0.0, 0.0, 0.0]
                expired = True
            else:
                expired = False
            target = list(robot.target)
        if expired:
            robot.event(event="stopped", why="expired")
        h, last = now - last, now
        k = min(1.0, h / a.lag)
        v = [vi + k * (ti - vi) for vi, ti in zip(v, target, strict=True)]
        c, s = math.cos(yaw), math.sin(yaw)
        vxw, vyw = c * v[0] - s * v[1], s * v[0] + c * v[1]
        x, y, yaw = x + h * vxw, y + h * vyw, yaw + h * v[2]
        tick += 1
        if tick % 2 == 0:
            msg = default.unitree_go_msg_dds__SportModeState_()
            msg.position = [x, y, 0.75]
            msg.velocity = [vxw, vyw, 0.0]
            msg.yaw_speed = v[2]
            msg.imu_state.rpy = [0.0, 0.0, yaw]
            msg.mode = 1 if any(target) else 0
            odom.Write(msg)
        time.sleep(max(0.0, dt - (time.monotonic() - now)))
    if stopping.is_set():
        robot.event(event="exit", velocity_requests=robot.velocity_requests)
    else:
        robot.event(event="exit", velocity_requests=robot.velocity_requests, why="--seconds")
    return 0


if __name__ == "__main__":
    sys.exit(main())
