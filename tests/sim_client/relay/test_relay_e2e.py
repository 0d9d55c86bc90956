"""The relay end to end on loopback: live service -> relay (subprocess) -> DDS -> fake G1.

One test, phases in sequence (one service, fake robot and relay start-up, ~10 s in all):
normal driving (rate and clamping), the service hanging (SIGSTOP), the pose stream stopping
(SIGUSR1 to the fake G1), SIGINT to the relay. "Stopped" = the fake G1's commanded target
became zero, by a zero request or by the SetVelocity duration running out.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("cyclonedds")

from tests.sim_client.test_navigate import _integrator_model, _start_server, _stop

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


def _events(log: Path) -> list[dict]:
    if not log.exists():
        return []
    return [json.loads(line) for line in log.read_text().splitlines() if line.strip()]


def _moving(e: dict) -> bool:
    return e.get("api") == 7105 and any(e["v"])


def _wait_for(log: Path, pred, after: float, timeout: float) -> dict:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for e in _events(log):
            if e["t"] > after and pred(e):
                return e
        time.sleep(0.05)
    raise AssertionError(f"no matching event within {timeout} s; last: {_events(log)[-5:]}")


def _first_stop(log: Path, after: float) -> float:
    e = _wait_for(log, lambda e: e.get("event") == "stopped", after, 3.0)
    return e["t"] - after


def test_relay_drives_the_fake_g1_and_stops_it(tmp_path: Path) -> None:
    store = tmp_path / "store"
    store.mkdir()
    server, url = _start_server(store)
    procs: list[subprocess.Popen] = []
    try:
        model = _integrator_model(url, tmp_path)
        domain = random.randint(1, 200)
        log = tmp_path / "g1.jsonl"
        g1 = subprocess.Popen([sys.executable, str(HERE / "fake_g1.py"), "--domain",
                               str(domain), "--log", str(log)], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(g1)
        assert g1.stdout is not None and g1.stdout.readline().strip() == "ready"
        scen = tmp_path / "open.json"
        scen.write_text(json.dumps(SCENARIO))
        err = (tmp_path / "relay.err").open("w")
        relay = subprocess.Popen(
            [sys.executable, "-m", "sim_client.cli", "relay", "--server", url, "--model", model,
             "--scenario", str(scen), "--backend", "unitree", "--pose", "odom",
             "--goal", "8.5,1.5", "--domain", str(domain), "--interface", "lo",
             "--peer", "127.0.0.1", "--vx=-0.2,0.3", "--deadline", str(DEADLINE)],
            cwd=REPO, stdout=subprocess.PIPE, stderr=err, text=True,
            env={**os.environ, "OMP_NUM_THREADS": "1"})
        procs.append(relay)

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
        err.close()
        text = (tmp_path / "relay.err").read_text()
        assert "no planner answer" in text or "unavailable" in text, text[-2000:]
        assert "pose is" in text and "interrupted" in text, text[-2000:]
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()
        os.kill(server.pid, signal.SIGCONT) if server.poll() is None else None
        _stop(server)
