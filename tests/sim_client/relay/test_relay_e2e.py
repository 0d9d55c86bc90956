"""The relay end to end on loopback: live service -> relay (subprocess) -> DDS -> fake G1.

Two tests. The first runs phases in sequence (one service, fake robot and relay start-up, ~10 s
in all): normal driving (rate and clamping), the service hanging (SIGSTOP), the pose stream
stopping (SIGUSR1 to the fake G1), SIGINT to the relay. "Stopped" = the fake G1's commanded
target became zero, by a zero request or by the SetVelocity duration running out. The second
lets an episode end normally (goal reached) and checks the exit status and the summary.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

pytest.importorskip("cyclonedds")

from tests.sim_client.relay.rig import (
    DEADLINE,
    SCENARIO,
    SLACK,
    events,
    first_stop,
    moving,
    rig,
    wait_for,
)


def test_relay_drives_the_fake_g1_and_stops_it(tmp_path: Path) -> None:
    with rig(tmp_path) as r:
        server, g1, log = r.server, r.g1, r.log
        assert g1 is not None
        relay = r.relay("--goal", "8.5,1.5", "--vx=-0.2,0.3")

        # 1. normal driving: ~10 Hz SetVelocity, vx clamped to 0.3
        first = wait_for(log, moving, 0.0, 20.0)
        time.sleep(2.5)
        win = [e for e in events(log) if e.get("api") == 7105
               and first["t"] + 0.5 <= e["t"] <= first["t"] + 2.5]
        assert 16 <= len(win) <= 23, len(win)  # 2 s at 10 Hz
        assert all(-0.2 <= e["v"][0] <= 0.3 + 1e-9 and e["d"] == pytest.approx(DEADLINE)
                   for e in win)
        assert max(e["v"][0] for e in win) == pytest.approx(0.3)
        assert any(e.get("api") == 7001 for e in events(log))  # FSM read at start-up

        # 2. the service stops answering
        t = time.monotonic()
        os.kill(server.pid, signal.SIGSTOP)
        try:
            assert first_stop(log, t) <= DEADLINE + SLACK
            time.sleep(0.8)
            assert not [e for e in events(log) if moving(e) and e["t"] > t + DEADLINE + SLACK]
        finally:
            os.kill(server.pid, signal.SIGCONT)
        wait_for(log, moving, time.monotonic(), 5.0)  # resumes

        # 3. the pose stream stops
        time.sleep(0.5)
        t = time.monotonic()
        g1.send_signal(signal.SIGUSR1)
        assert first_stop(log, t) <= DEADLINE + SLACK
        time.sleep(0.6)
        assert not [e for e in events(log) if moving(e) and e["t"] > t + DEADLINE + SLACK]
        g1.send_signal(signal.SIGUSR1)
        wait_for(log, moving, time.monotonic(), 3.0)

        # 4. SIGINT of the relay
        time.sleep(0.5)
        t = time.monotonic()
        relay.send_signal(signal.SIGINT)
        # the robot must stop within the deadline (next line); the process's exit (DDS
        # teardown, interpreter exit) took over 10 s once on a machine at load 7
        assert relay.wait(30) == 130
        assert first_stop(log, t) <= DEADLINE + SLACK
        last = [e for e in events(log) if e.get("api") == 7105][-1]
        assert last["v"] == [0.0, 0.0, 0.0]
        text = r.err_path.read_text()
        assert "no planner answer" in text or "unavailable" in text, text[-2000:]
        assert "pose is" in text and "interrupted" in text, text[-2000:]


def test_relay_episode_ends_at_the_goal_and_at_the_time_limit(tmp_path: Path) -> None:
    """Normal ends: goal reached (exit 0) and the scenario's time limit (exit 1), each with the
    summary on stdout, the shutdown logged and the robot told to stop. Every normal end used to
    crash reading ``wd.wall0`` (issue 12, bug 3); SIGINT was the only end a test covered."""
    with rig(tmp_path) as r:
        relay = r.relay("--goal", "1.3,1.5")
        out, _ = relay.communicate(timeout=60)
        text = r.err_path.read_text()
        assert relay.returncode == 0, text[-2000:]
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["outcome"] == "goal_reached" and summary["goal"] == [1.3, 1.5]
        assert 0.0 < summary["t_end"] < 30.0
        assert summary["commands_sent"] > 0 and summary["replans"] > 0
        assert "episode ended: goal_reached" in text
        last = [e for e in events(r.log) if e.get("api") == 7105][-1]
        assert last["v"] == [0.0, 0.0, 0.0]

        # the same robot, a far goal and a 2 s limit: the episode ends by the time limit
        r.scenario.write_text(json.dumps({**SCENARIO, "time_limit_s": 2.0}))
        t = time.monotonic()
        relay = r.relay("--goal", "8.5,1.5")
        out, _ = relay.communicate(timeout=60)
        text = r.err_path.read_text()
        assert relay.returncode == 1, text[-2000:]
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["outcome"] == "time_limit", summary
        assert 2.0 <= summary["t_end"] < 3.0 and summary["commands_sent"] > 0
        assert "episode ended: time_limit" in text
        last = [e for e in events(r.log) if e.get("api") == 7105 and e["t"] > t][-1]
        assert last["v"] == [0.0, 0.0, 0.0]
