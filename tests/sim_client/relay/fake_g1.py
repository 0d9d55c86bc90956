"""A fake G1 "loco" service for the relay tests: real DDS (cyclonedds) on loopback.

``python tests/sim_client/relay/fake_g1.py --domain D --log FILE`` answers the loco RPC on
``rt/api/sport/request`` (7001 GetFsmId, 7101 SetFsmId, 7105 SetVelocity honouring its
``duration``), integrates the commanded body velocity through a first-order lag (``--lag``,
0.15 s) at 100 Hz and publishes ``rt/odommodestate`` at 50 Hz (world-frame velocity, yaw in
``imu_state.rpy[2]``). SIGUSR1 pauses/resumes the odometry (the "pose stream stops" test).

Every request and every change of the commanded target to zero (by a request, or by the
duration running out) is appended to ``--log`` as one JSON line with ``time.monotonic()``
(system-wide on Linux, so the test compares it with its own clock).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from sim_client.relay import unitree as U


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--log", required=True)
    ap.add_argument("--lag", type=float, default=0.15)
    ap.add_argument("--start", default="0.5,1.5,0.0", help="x,y,yaw")
    a = ap.parse_args()

    dom = U.DdsDomain(a.domain, U.dds_config("lo", ["127.0.0.1"]))
    service = U.DEFAULT_SERVICE
    reqs = U.DataReader(dom.participant, dom.topic(U.request_topic(service), U.Request_))
    resp = U.DataWriter(dom.participant, dom.topic(U.response_topic(service), U.Response_))
    odom = U.DataWriter(dom.participant, dom.topic(U.ODOM_TOPIC, U.SportModeState_))
    logf = open(a.log, "a", buffering=1)  # noqa: SIM115 - lives as long as the process

    def event(**kw: Any) -> None:
        logf.write(json.dumps({"t": time.monotonic(), **kw}) + "\n")

    paused = [False]
    logged_paused = False  # what the log last said; the main loop writes the change

    def toggle(signum: int, frame: object) -> None:
        # Only the flag: a handler that wrote the log could run while the main loop was inside
        # logf.write (a reentrant call on its buffer: the process died, and every event after
        # it was missing). The SIGTERM handler below does the same for the same reason.
        paused[0] = not paused[0]

    signal.signal(signal.SIGUSR1, toggle)
    signal.signal(signal.SIGTERM, lambda s, f: sys.exit(0))

    x, y, yaw = map(float, a.start.split(","))
    v = [0.0, 0.0, 0.0]
    target = [0.0, 0.0, 0.0]
    until = 0.0
    fsm = U.FSM_START
    dt = 0.01
    last = time.monotonic()
    tick = 0
    print("ready", flush=True)
    while True:
        now = time.monotonic()
        if paused[0] != logged_paused:
            logged_paused = paused[0]
            event(event="odom_paused" if logged_paused else "odom_resumed")
        for r in reqs.take(64):
            if not isinstance(r, U.Request_):
                continue
            api = r.header.identity.api_id
            p = json.loads(r.parameter) if r.parameter else {}
            data = ""
            if api == U.API_SET_VELOCITY:
                was_moving = any(target)
                target = [float(c) for c in p["velocity"]]
                until = now + float(p.get("duration", 1.0))
                event(api=api, v=target, d=p.get("duration"))
                if was_moving and not any(target):
                    event(event="stopped", why="request")
            elif api == U.API_SET_FSM_ID:
                fsm = int(p["data"])
                event(api=api, fsm=fsm)
            elif api == U.API_GET_FSM_ID:
                data = json.dumps({"data": fsm})
                event(api=api)
            resp.write(U.Response_(header=U.ResponseHeader_(identity=r.header.identity),
                                   data=data))
        if any(target) and now >= until:
            target = [0.0, 0.0, 0.0]
            event(event="stopped", why="expired")
        h = now - last
        last = now
        k = min(1.0, h / a.lag)
        v = [vi + k * (ti - vi) for vi, ti in zip(v, target, strict=True)]
        c, s = math.cos(yaw), math.sin(yaw)
        vxw, vyw = c * v[0] - s * v[1], s * v[0] + c * v[1]
        x, y, yaw = x + h * vxw, y + h * vyw, yaw + h * v[2]
        tick += 1
        if tick % 2 == 0 and not paused[0]:
            msg = U.SportModeState_(position=[x, y, 0.75], velocity=[vxw, vyw, 0.0],
                                    yaw_speed=v[2])
            msg.imu_state.rpy = [0.0, 0.0, yaw]
            odom.write(msg)
        time.sleep(max(0.0, dt - (time.monotonic() - now)))


if __name__ == "__main__":
    sys.exit(main())
