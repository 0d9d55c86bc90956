"""The relay against a fake G1 built on Unitree's own classes (issue 12, conformance (b)).

``vendor_side/fake_g1.py`` runs in the vendor venv (Python 3.10, ``unitree-sdk2`` 1.0.1 on
``cyclonedds`` 0.10.2): the SDK's RPC ``Server`` answers the loco API and its
``ChannelPublisher`` sends ``SportModeState_`` odometry integrating the received velocities,
on a random DDS domain restricted to loopback. A live service (integrator model) and the relay
(subprocess, our cyclonedds 11 types) drive it. What must hold:

* an episode ends ``goal_reached``, exit 0, with its summary; the vendor side decoded every
  SetVelocity the relay sent (its count equals the relay's), none failed to decode, and it
  is still running afterwards (the Cyclone 0.10.2 peer used to crash on our old types);
* a robot not in a walking FSM mode gets no velocity (only the stop on the way out), and
  the relay exits 2 saying so;
* SetVelocity error answers make the relay stop the robot, log them, and give up after 3
  (``robot_error``, exit 1);
* a wrong ``--service-name`` fails at start-up with the hint to try the other name.
"""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import pytest

pytest.importorskip("cyclonedds")

from tests.sim_client.relay.rig import events, moving, rig
from tests.sim_client.relay.vendor import SIDE, vendor_python


def _vendor_g1(*flags: str) -> list[str]:
    return [vendor_python(), str(SIDE / "fake_g1.py"), *flags]


def _survives(r_g1: object, log: Path) -> None:
    """The vendor process still runs, then ends cleanly on SIGTERM (its last log line)."""
    import subprocess

    assert isinstance(r_g1, subprocess.Popen)
    assert r_g1.poll() is None, "the vendor-side fake G1 died"
    r_g1.send_signal(signal.SIGTERM)
    assert r_g1.wait(10) == 0
    assert events(log)[-1]["event"] == "exit"


def test_relay_reaches_the_goal_on_the_vendor_g1(tmp_path: Path) -> None:
    g1 = _vendor_g1()
    with rig(tmp_path, g1) as r:
        relay = r.relay("--goal", "1.3,1.5")
        out, _ = relay.communicate(timeout=60)
        text = r.err_path.read_text()
        assert relay.returncode == 0, text[-2000:]
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["outcome"] == "goal_reached", summary
        assert summary["commands_sent"] > 0 and summary["replans"] > 0
        robot = summary["robot"]
        assert robot["fsm"] == 500 and robot["error_codes"] == [] and robot["failure"] is None
        sent = robot["requests"]["7105"]
        assert sent >= summary["commands_sent"]  # the commands, and the stops
        deadline = time.monotonic() + 3.0  # the last requests may still be in flight
        while time.monotonic() < deadline:
            got = [e for e in events(r.log) if e.get("api") == 7105]
            if len(got) >= sent:
                break
            time.sleep(0.1)
        assert len(got) == sent, (len(got), sent)
        assert not [e for e in events(r.log) if e.get("event") == "bad_request"]
        assert got[-1]["v"] == [0.0, 0.0, 0.0]
        assert any(e.get("api") == 7001 for e in events(r.log))  # the FSM was checked
        # the vendor's answers decoded on our side: all but those to the two stops on the way
        # out (the watchdog's and the backend's), which come after our reader has ended
        assert robot["responses"] >= sent + 1 - 2
        assert r.g1 is not None
        _survives(r.g1, r.log)

        # not walking (FSM 1, damping): no velocity, exit 2, the reason on stderr
        r.start_g1([*g1, "--fsm", "1"])
        relay = r.relay("--goal", "1.3,1.5")
        relay.communicate(timeout=60)
        text = r.err_path.read_text()
        assert relay.returncode == 2, text[-2000:]
        assert "FSM id is 1, not a walking mode" in text and "--set-fsm 500" in text
        assert not [e for e in events(r.log) if moving(e)]  # a stop on the way out at most

        # error answers: stop at each, give up after 3
        r.start_g1([*g1, "--error-code", "3205", "--error-after", "5"])
        relay = r.relay("--goal", "8.5,1.5")
        out, _ = relay.communicate(timeout=60)
        text = r.err_path.read_text()
        assert relay.returncode == 1, text[-2000:]
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["outcome"] == "robot_error", summary
        assert summary["robot"]["error_codes"][:3] == [3205] * 3
        assert "3205 (lease denied" in text and "giving up" in text
        assert summary["commands_sent"] <= 5 + 3 + 2  # gave up within a few ticks
        # the loop ended: its last request was a stop
        assert [e for e in events(r.log) if e.get("api") == 7105][-1]["v"] == [0.0, 0.0, 0.0]

        # a service name the robot does not serve: a start-up error with the hint
        relay = r.relay("--goal", "1.3,1.5", "--service-name", "loco")
        relay.communicate(timeout=60)
        text = r.err_path.read_text()
        assert relay.returncode == 2, text[-2000:]
        assert "--service-name sport" in text
        _survives(r.g1, r.log)


def test_the_first_call_waits_for_a_robot_that_comes_up_later(tmp_path: Path) -> None:
    """A CI failure (no answer to GetFsmId in 2 s): the relay wrote its first request before
    discovery had paired it with the robot's server, and a request nobody reads is gone. Now
    :meth:`UnitreeLoco.call` waits for the pairing, as the SDK's ``Write(sample, timeout)``
    does. Here the vendor's server starts only after the call was made."""
    import random
    import subprocess
    import threading

    from sim_client.relay.unitree import DdsDomain, UnitreeLoco, dds_config

    vendor = _vendor_g1()  # skips (or fails) here, before any thread is started
    domain = random.randint(1, 200)
    loco = UnitreeLoco(DdsDomain(domain, dds_config("lo", ["127.0.0.1"])))
    got: list[object] = []

    def call() -> None:
        try:
            got.append(loco.call(7001, timeout=20.0))
        except Exception as exc:  # reported by the assertion below, not by the thread
            got.append(exc)

    caller = threading.Thread(target=call, daemon=True)
    caller.start()
    time.sleep(0.5)  # the request would have been written (and lost) by now
    log = tmp_path / "g1.jsonl"
    g1 = subprocess.Popen([*vendor, "--domain", str(domain), "--log", str(log),
                           "--fsm", "501"], stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
    try:
        caller.join(30)
        assert got == [{"data": 501}], got
        assert len([e for e in events(log) if e.get("api") == 7001]) >= 1
    finally:
        loco.close()
        g1.terminate()
        g1.wait(10)
