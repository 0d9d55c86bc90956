"""``koopnav-sim relay collect``: the geofence (math, no robot), then collection runs on the
fake G1 built on Unitree's classes (vendor venv) against a live service.

On the fake G1 (one service, one robot restarted per case): three trajectories (the three
strategies) whose logs the service accepts (uploaded, read back) and whose commands are the
simulator's schedules for that seed, clamped; a robot at the fence's edge pushed outward is
steered back and never leaves; a robot outside the fence is stopped at once (``geofence``,
exit 1); the stop file ends the run (``operator_stop``, exit 0).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from sim_client.data.commands import CommandConfig, make_schedule
from sim_client.nav.loop import RobotState
from sim_client.relay.collect import Geofence
from tests.sim_client.relay.rig import DEADLINE, REPO, SCENARIO, Rig, events, moving, rig
from tests.sim_client.relay.vendor import SIDE, vendor_python

BOX = (0.0, 0.0, 9.0, 6.0)


def _state(x: float, y: float, yaw: float = 0.0) -> RobotState:
    return RobotState(t=0.0, px=x, py=y, yaw=yaw, vx=0.0, vy=0.0, wz=0.0, phase=None)


def test_geofence_clearance_is_bounds_and_obstacles_minus_the_margin() -> None:
    f = Geofence(BOX, [{"type": "circle", "center": [6.0, 3.0], "radius": 1.0}], margin=0.5)
    assert f.clearance(4.0, 3.0) == pytest.approx(0.5)  # 1 m from the circle's edge
    assert f.clearance(1.0, 3.0) == pytest.approx(0.5)  # 1 m from the left side
    assert f.clearance(0.2, 3.0) == pytest.approx(-0.3)
    ux, uy = f.inward(0.7, 3.0)
    assert (ux, uy) == pytest.approx((1.0, 0.0), abs=1e-6)


def test_geofence_steers_back_near_the_edge_and_stops_outside() -> None:
    f = Geofence(BOX, [], margin=0.5, soft=0.5, home_speed=0.2)
    out = (0.0, -0.3, 0.0)  # walking toward y = 0
    assert f.steer(_state(4.5, 3.0), out) == (out, pytest.approx(2.5))
    # halfway into the soft band: half the command, half the walk inward (+y world = +y body)
    cmd, c = f.steer(_state(4.5, 0.75), out)
    assert c == pytest.approx(0.25) and cmd is not None
    assert cmd[1] == pytest.approx(0.5 * -0.3 + 0.5 * 0.2)
    assert cmd[2] == pytest.approx(0.5 * math.pi / 2)  # turning toward the inside
    # the same, facing +y: inward is straight ahead in the body frame
    cmd, _ = f.steer(_state(4.5, 0.75, math.pi / 2), (0.0, 0.0, 0.0))
    assert cmd == pytest.approx((0.1, 0.0, 0.0), abs=1e-9)
    assert f.steer(_state(4.5, 0.4), out)[0] is None


# --- on the vendor's fake G1 ------------------------------------------------------------------

def _collect(r: Rig, tmp: Path, name: str, *flags: str) -> tuple[int, dict[str, Any]]:
    """``koopnav-sim relay collect`` against the rig's robot; exit status and summary."""
    out = tmp / name
    p = subprocess.run(
        [sys.executable, "-m", "sim_client.cli", "relay", "collect", "--server",
         r.url, "--scenario", str(r.scenario), "--pose", "odom",
         "--domain", str(r.domain), "--interface", "lo", "--peer", "127.0.0.1",
         "--deadline", str(DEADLINE), "--out", str(out), "--settle", "0.2",
         # ticks here are late by several periods at times (2 cores shared by parallel test
         # runs): the default 10 ms is for the robot laptop; rows stay on nominal ticks
         "--max-tick-error", "0.25", *flags],
        cwd=REPO, capture_output=True, text=True, timeout=120,
        env={**os.environ, "OMP_NUM_THREADS": "1"})
    (tmp / f"{name}.err").write_text(p.stderr)
    lines = p.stdout.strip().splitlines()
    assert lines, p.stderr[-2000:]
    return p.returncode, dict(json.loads(lines[-1]))


def test_relay_collect_on_the_vendor_g1(tmp_path: Path) -> None:
    pytest.importorskip("cyclonedds")

    g1 = [vendor_python(), str(SIDE / "fake_g1.py")]
    with rig(tmp_path, [*g1, "--start", "4.5,3.0,0.0"]) as r:
        r.scenario.write_text(json.dumps({**SCENARIO, "bounds": list(BOX)}))

        # 1. three trajectories, uploaded (the service reads them back) and fitted phase-free
        # (short windows: the logs are 2 s)
        rc, s = _collect(r, tmp_path, "c1", "--trajectories", "3", "--duration", "2",
                         "--seed", "7", "--vx=-0.2,0.2", "--vy=-0.1,0.1", "--wz=-0.3,0.3",
                         "--upload", "--fit", "--fit-spec",
                         '{"dt": 0.1, "window": 6, "validation_fraction": 0}')
        assert rc == 0, (tmp_path / "c1.err").read_text()[-2000:]
        assert s["outcome"] == "completed" and s["trajectories"] == 3
        assert len(s["uploaded"]) == 3
        assert s["fit_model"] == {"kind": "se2_koopman", "phase": False}
        model = httpx.get(f"{r.url}/v1/models/{s['model_id']}", timeout=5).json()
        assert model["spec"]["kind"] == "se2_koopman" and model["spec"]["phase"] is False, model
        cfg = CommandConfig(vx=(-0.2, 0.2), vy=(-0.1, 0.1), wz=(-0.3, 0.3))
        for i, (name, log_id) in enumerate(zip(s["logs"], s["uploaded"], strict=True)):
            f = tmp_path / "c1" / name
            header = f.read_text().splitlines()[0].split(",")
            assert header == ["t", "px", "py", "yaw", "vx", "vy", "wz", "cmd_vx", "cmd_vy",
                              "cmd_wz"]  # no phase on hardware
            rows = np.loadtxt(f, delimiter=",", skiprows=1)
            assert len(rows) == 100
            assert np.median(np.diff(rows[:, 0])) == pytest.approx(0.02, rel=0.1)  # 50 Hz
            meta = json.loads(f.with_suffix(".json").read_text())
            assert meta["strategy"] == ("uniform", "linear", "normal")[i]
            assert "geofence_ticks" not in meta
            sch = make_schedule(meta["strategy"], 100, cfg, np.random.default_rng(
                np.random.SeedSequence(7, spawn_key=(i,))))
            assert rows[:, 7:10] == pytest.approx(sch.commands, abs=1e-6)
            stored = httpx.get(f"{r.url}/v1/logs/{log_id}", timeout=5).json()
            assert stored["id"] == log_id and stored["samples"] == 100, stored
        assert r.g1 is not None and r.g1.poll() is None

        # 2. at the fence's edge, pushed outward: steered back, never outside
        r.start_g1([*g1, "--start", "4.5,0.9,0.0"])  # clearance 0.9 - 0.5 = 0.4 < soft 0.5
        # (the schedule: vy = -0.2 always; the clamp limits stay wider, so the blend passes)
        rc, s = _collect(r, tmp_path, "c2", "--trajectories", "1", "--duration", "4",
                         "--range-vx", "0", "--range-vy=-0.2,-0.2", "--range-wz", "0",
                         "--wz", "0")
        assert rc == 0, (tmp_path / "c2.err").read_text()[-2000:]
        rows = np.loadtxt(tmp_path / "c2" / s["logs"][0], delimiter=",", skiprows=1)
        assert rows[:, 2].min() > 0.5  # py never crossed the fence at y = margin
        assert rows[-1, 8] > -0.2 + 0.05  # the sent vy is the blend, not the schedule's
        meta = json.loads((tmp_path / "c2" / "traj_00000.json").read_text())
        assert meta["geofence_ticks"] > 150

        # 3. outside the fence: stopped at once, nothing moving sent
        r.start_g1([*g1, "--start", "4.5,0.3,0.0"])
        rc, s = _collect(r, tmp_path, "c3", "--trajectories", "1", "--duration", "2")
        assert rc == 1 and s["outcome"] == "geofence", s
        assert not [e for e in events(r.log) if moving(e)]
        assert "outside the geofence" in (tmp_path / "c3.err").read_text()

        # 4. the operator's stop file
        stop = tmp_path / "STOP"
        stop.write_text("")
        rc, s = _collect(r, tmp_path, "c4", "--trajectories", "2", "--duration", "2",
                         "--stop-file", str(stop))
        assert rc == 0 and s["outcome"] == "operator_stop" and s["trajectories"] == 0, s
