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
import random
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("cyclonedds")

from tests.helpers import stop_server
from tests.sim_client.helpers import integrator_model, start_service

REPO = Path(__file__).resolve().parents[3]
HERE = Path(__file__).resolve().parent
DEADLINE = 0.3
SLACK = 0.15  # scheduling on a shared 2-core machine

SCENARIO = {
    "name": "open_test", "bounds": [0.0, 0.0, 9.0, 3.0], "obstacles": [],
    "start": {"region": [0.3, 1.3, 0.7, 1.7]}, "goal": {"region": [8.3, 1.3, 8.7, 1.7]},
    "time_limit_s": 60.0, "footprint": "paper_one_circle", "goal_tolerance": 0.2,
    "speed": 0.5, "horizon": 4,
}


Event = dict[str, Any]


def _events(log: Path) -> list[Event]:
    if not log.exists():
        return []
    return [json.loads(line) for line in log.read_text().splitlines() if line.strip()]


def _moving(e: Event) -> bool:
    return e.get("api") == 7105 and any(e["v"])


def _wait_for(log: Path, pred: Callable[[Event], bool], after: float, timeout: float) -> Event:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for e in _events(log):
            if e["t"] > after and pred(e):
                return e
        time.sleep(0.05)
    raise AssertionError(f"no matching event within {timeout} s; last: {_events(log)[-5:]}")


def _first_stop(log: Path, after: float) -> float:
    e = _wait_for(log, lambda e: e.get("event") == "stopped", after, 3.0)
    return float(e["t"]) - after


class _Rig:
    """A live service with an integrator model, the fake G1 on a random DDS domain, and the
    relay subprocesses started against them."""

    def __init__(self, tmp: Path, server: subprocess.Popen[bytes], url: str) -> None:
        self.tmp, self.server, self.url = tmp, server, url
        self.model = integrator_model(url, tmp)
        self.domain = random.randint(1, 200)
        self.log = tmp / "g1.jsonl"
        self.procs: list[subprocess.Popen[str]] = []
        self.g1 = subprocess.Popen([sys.executable, str(HERE / "fake_g1.py"), "--domain",
                                    str(self.domain), "--log", str(self.log)], cwd=REPO,
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.procs.append(self.g1)
        assert self.g1.stdout is not None and self.g1.stdout.readline().strip() == "ready"
        self.scenario = tmp / "open.json"
        self.scenario.write_text(json.dumps(SCENARIO))
        self.err_path = tmp / "relay.err"

    def relay(self, *flags: str) -> subprocess.Popen[str]:
        """``koopnav-sim relay`` (unitree backend, odometry) with ``flags`` added; its stderr
        goes to :attr:`err_path`."""
        with self.err_path.open("w") as err:
            p = subprocess.Popen(
                [sys.executable, "-m", "sim_client.cli", "relay", "--server", self.url,
                 "--model", self.model, "--scenario", str(self.scenario), "--backend",
                 "unitree", "--pose", "odom", "--domain", str(self.domain), "--interface",
                 "lo", "--peer", "127.0.0.1", "--deadline", str(DEADLINE), *flags],
                cwd=REPO, stdout=subprocess.PIPE, stderr=err, text=True,
                env={**os.environ, "OMP_NUM_THREADS": "1"})
        self.procs.append(p)
        return p


@contextmanager
def _rig(tmp: Path) -> Iterator[_Rig]:
    store = tmp / "store"
    store.mkdir()
    server, url = start_service(store)
    rig: _Rig | None = None
    try:
        rig = _Rig(tmp, server, url)
        yield rig
    finally:
        for p in rig.procs if rig else []:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()
        if server.poll() is None:
            os.kill(server.pid, signal.SIGCONT)
        stop_server(server)


def test_relay_drives_the_fake_g1_and_stops_it(tmp_path: Path) -> None:
    with _rig(tmp_path) as rig:
        server, g1, log = rig.server, rig.g1, rig.log
        relay = rig.relay("--goal", "8.5,1.5", "--vx=-0.2,0.3")

        # 1. normal driving: ~10 Hz SetVelocity, vx clamped to 0.3
        first = _wait_for(log, _moving, 0.0, 20.0)
        time.sleep(2.5)
        win = [e for e in _events(log) if e.get("api") == 7105
               and first["t"] + 0.5 <= e["t"] <= first["t"] + 2.5]
        assert 16 <= len(win) <= 23, len(win)  # 2 s at 10 Hz
        assert all(-0.2 <= e["v"][0] <= 0.3 + 1e-9 and e["d"] == pytest.approx(DEADLINE)
                   for e in win)
        assert max(e["v"][0] for e in win) == pytest.approx(0.3)
        assert any(e.get("api") == 7001 for e in _events(log))  # FSM read at start-up

        # 2. the service stops answering
        t = time.monotonic()
        os.kill(server.pid, signal.SIGSTOP)
        try:
            assert _first_stop(log, t) <= DEADLINE + SLACK
            time.sleep(0.8)
            assert not [e for e in _events(log) if _moving(e) and e["t"] > t + DEADLINE + SLACK]
        finally:
            os.kill(server.pid, signal.SIGCONT)
        _wait_for(log, _moving, time.monotonic(), 5.0)  # resumes

        # 3. the pose stream stops
        time.sleep(0.5)
        t = time.monotonic()
        g1.send_signal(signal.SIGUSR1)
        assert _first_stop(log, t) <= DEADLINE + SLACK
        time.sleep(0.6)
        assert not [e for e in _events(log) if _moving(e) and e["t"] > t + DEADLINE + SLACK]
        g1.send_signal(signal.SIGUSR1)
        _wait_for(log, _moving, time.monotonic(), 3.0)

        # 4. SIGINT of the relay
        time.sleep(0.5)
        t = time.monotonic()
        relay.send_signal(signal.SIGINT)
        assert relay.wait(10) == 130
        assert _first_stop(log, t) <= DEADLINE + SLACK
        last = [e for e in _events(log) if e.get("api") == 7105][-1]
        assert last["v"] == [0.0, 0.0, 0.0]
        text = rig.err_path.read_text()
        assert "no planner answer" in text or "unavailable" in text, text[-2000:]
        assert "pose is" in text and "interrupted" in text, text[-2000:]


def test_relay_episode_ends_at_the_goal_and_at_the_time_limit(tmp_path: Path) -> None:
    """Normal ends: goal reached (exit 0) and the scenario's time limit (exit 1), each with the
    summary on stdout, the shutdown logged and the robot told to stop. Every normal end used to
    crash reading ``wd.wall0`` (issue 12, bug 3); SIGINT was the only end a test covered."""
    with _rig(tmp_path) as rig:
        relay = rig.relay("--goal", "1.3,1.5")
        out, _ = relay.communicate(timeout=60)
        text = rig.err_path.read_text()
        assert relay.returncode == 0, text[-2000:]
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["outcome"] == "goal_reached" and summary["goal"] == [1.3, 1.5]
        assert 0.0 < summary["t_end"] < 30.0
        assert summary["commands_sent"] > 0 and summary["replans"] > 0
        assert "episode ended: goal_reached" in text
        last = [e for e in _events(rig.log) if e.get("api") == 7105][-1]
        assert last["v"] == [0.0, 0.0, 0.0]

        # the same robot, a far goal and a 2 s limit: the episode ends by the time limit
        rig.scenario.write_text(json.dumps({**SCENARIO, "time_limit_s": 2.0}))
        t = time.monotonic()
        relay = rig.relay("--goal", "8.5,1.5")
        out, _ = relay.communicate(timeout=60)
        text = rig.err_path.read_text()
        assert relay.returncode == 1, text[-2000:]
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["outcome"] == "time_limit", summary
        assert 2.0 <= summary["t_end"] < 3.0 and summary["commands_sent"] > 0
        assert "episode ended: time_limit" in text
        last = [e for e in _events(rig.log) if e.get("api") == 7105 and e["t"] > t][-1]
        assert last["v"] == [0.0, 0.0, 0.0]
