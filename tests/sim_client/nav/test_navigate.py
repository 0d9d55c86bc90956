"""Navigation episodes over HTTP (paper section VI-D): the CLI end to end, and the robot
standing when the service dies.

Marked ``sim``: they skip without the G1 assets. The episodes run against ``python -m service``
on 127.0.0.1 with an ``integrator`` model (fitted from one synthetic log in well under a
second), so they test the loop, not a learned model.
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from sim_client.cli import main
from sim_client.client import ServiceClient
from sim_client.g1 import constants as C
from sim_client.nav import scenarios as S
from sim_client.nav.loop import Command, NavConfig, run_episode, summarize
from sim_client.nav.sim_robot import SimRobot
from tests.helpers import stop_server
from tests.sim_client.helpers import integrator_model, start_service
from tests.sim_client.test_bags import read_recording

Live = tuple[subprocess.Popen[bytes], str, str]


@pytest.fixture
def live(tmp_path: Path) -> Iterator[Live]:
    """A fresh service (killable by the test) and an integrator model on it."""
    store = tmp_path / "store"
    store.mkdir()
    proc, url = start_service(store)
    try:
        yield proc, url, integrator_model(url, tmp_path)
    finally:
        stop_server(proc)


@pytest.mark.sim
def test_corridor_episode_end_to_end(assets_dir: Path, live: Live, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    _, url, model_id = live
    out = tmp_path / "ep"
    rc = main(["navigate", "--server", url, "--model", model_id, "--scenario", "corridor_70",
               "--seed", "0", "--out", str(out), "--assets", str(assets_dir),
               "--record", str(out / "episode.mcap")])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("success", "time_s", "mean_violation", "max_violation", "contacts", "fell",
                "solve_ms_p50", "solve_ms_p99"):
        assert key in summary
    assert rc == 0 and summary["success"] and not summary["fell"]
    assert summary["time_s"] <= 10.0 and summary["contacts"] == 0
    saved = json.loads((out / "summary.json").read_text())
    # with the defaults (measured footprint, 0.03 m margin) the MPC may stand the robot for a
    # tick when a constraint binds; nothing else may happen
    assert saved["success"] and {i["kind"] for i in saved["incident_log"]} <= {"status"}
    assert saved["footprint"] == C.DEFAULT_FOOTPRINT and saved["margin"] == C.DEFAULT_MARGIN
    traj = np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)
    assert len(traj) >= 100 and np.all(np.diff(traj["t"]) > 0)
    # the recording, opened by the viewer's own reader (Foxglove's mcap + its ROS 2 decoder)
    counts = read_recording(out / "episode.mcap")
    assert counts["/odom"] == len(traj) and counts["/walls"] == 1
    assert counts["/mpc/predicted"] == summary["replans"] >= 10


@pytest.mark.sim
def test_server_killed_mid_episode_robot_stands(assets_dir: Path, live: Live) -> None:
    proc, url, model_id = live
    sc = S.load("corridor_70")
    start, goal = sc.sample(0)
    robot = SimRobot(sc, start, 0, assets_dir)
    killed_at: list[float] = []

    class KillingSink:
        """Applies commands to the robot, and kills the server 2 s into the episode."""

        def apply(self, command: Command, duration_s: float) -> None:
            robot.apply(command, duration_s)
            if not killed_at and robot.read().t >= 2.0:
                proc.kill()
                proc.wait(5)
                killed_at.append(robot.read().t)

    with ServiceClient(url) as client:
        ep = run_episode(sc, NavConfig(model_id=model_id, give_up_s=2.0), client, robot,
                         KillingSink(), goal)
    summary = summarize(sc, ep, robot.rows)
    assert killed_at and summary["outcome"] == "service_unavailable"
    assert not summary["fell"] and not summary["success"]
    first = ep.incidents[0]
    assert first["kind"] == "unavailable" and "cannot reach" in first["message"]
    assert killed_at[0] <= first["t"] <= killed_at[0] + 0.5
    # From the incident on, the robot was only ever told to stand ...
    after = [r for r in robot.rows if r["t"] > first["t"] + 1e-9]
    assert after and all(r["cmd_vx"] == r["cmd_vy"] == r["cmd_wz"] == 0.0 for r in after)
    # ... and it did: walking ~0.5 m/s before, slow 0.5 s later, upright throughout.
    speed = {round(r["t"], 2): float(np.hypot(r["vx"], r["vy"])) for r in robot.rows}
    t_stop = round(first["t"] + 0.5, 2)
    assert speed[t_stop] < 0.25, speed[t_stop]
    assert ep.incidents[-1]["kind"] == "give_up"
