"""Navigation (issue 5, paper section VI-D): scenarios, walls, footprint, episodes over HTTP.

Scenario tests need nothing; the others are marked ``sim`` and skip without the G1 assets. The
episodes run against ``python -m service`` on 127.0.0.1 with an ``integrator`` model (fitted
from one synthetic log in well under a second), so they test the loop, not a learned model.
"""

from __future__ import annotations

import copy
import json
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from sim_client import scenarios as S
from tests.helpers import spawn_server, stop_server

REPO = Path(__file__).resolve().parents[2]


# --- scenarios (no simulator) ------------------------------------------------------------------


def test_every_builtin_loads_and_samples_inside_its_sets() -> None:
    assert {"corridor_70", "corridor_55", "corridor_46", "corridor_offset", "corridor_L",
            "maze_90", "maze_80"} <= set(S.names())
    for name in S.names():
        sc = S.load(name)
        (sx, sy, _), (gx, gy) = sc.sample(3)
        assert S.min_signed_distance([[sx, sy], [gx, gy]], sc.obstacles).min() >= \
            S.circumscribed_radius(sc.footprint)
    assert S.load("corridor_55").footprint == [{"offset": [0.0, 0.0], "radius": 0.2}]
    assert len(S.load("maze_90").footprint) == 2
    assert S.load("corridor_70").sample(5) == S.load("corridor_70").sample(5)


def test_sample_keeps_the_clearance_asked_for() -> None:
    """A benchmark draws pairs clear of its widest footprint, so the planner never rejects one
    (corridor_L seed 0 used to draw a goal 0.205 m from a wall, under g1_measured's 0.213 m)."""
    sc = S.load("corridor_L")
    need = S.half_width(sc.with_footprint("g1_measured").footprint)
    assert need == pytest.approx(0.213, abs=1e-3)
    for seed in range(40):
        (sx, sy, _), (gx, gy) = sc.sample(seed, need)
        assert S.min_signed_distance([[sx, sy], [gx, gy]], sc.obstacles).min() >= need
    with pytest.raises(S.ScenarioError, match=r"no start 5\.000 m from every wall"):
        sc.sample(0, 5.0)


def _base() -> dict:
    return copy.deepcopy(S.load("corridor_70").raw)


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda d: d["obstacles"].append({"type": "blob", "center": [1, 1]}),
         "unknown shape 'blob'"),
        (lambda d: d.update(start={"region": [1.7, 1.0, 2.0, 1.2]}), "start overlaps obstacles[0]"),
        (lambda d: d.update(goal={"region": [5.0, 1.0, 5.5, 2.0]}),
         "goal: (5.00, 1.00) is outside"),
        (lambda d: d.update(footprint="huge"), "unknown footprint 'huge'"),
        (lambda d: d.update(time_limit_s=-1), "time_limit_s"),
        (lambda d: d["obstacles"].append({"type": "polygon", "vertices": [[0, 0], [1, 1], [1, 0],
                                                                          [0, 1]]}), "convex"),
    ],
)
def test_invalid_scenario_gets_one_clear_error(edit, needle: str) -> None:
    data = _base()
    edit(data)
    with pytest.raises(S.ScenarioError) as ei:
        S.validate(data, "bad.json")
    assert needle in str(ei.value) and str(ei.value).startswith("scenario bad.json is invalid")


def test_several_problems_are_reported_together_and_unknown_names_list_builtins(
        tmp_path: Path) -> None:
    data = _base()
    data["obstacles"].append({"type": "blob"})
    data["goal"] = {"region": [9, 9, 9.5, 9.5]}
    with pytest.raises(S.ScenarioError, match=r"blob.*; goal: .* outside"):
        S.validate(data)
    with pytest.raises(S.ScenarioError, match="corridor_55, corridor_70"):
        S.load("corridor_99")
    bad = tmp_path / "x.json"
    bad.write_text("{not json")
    with pytest.raises(S.ScenarioError, match="cannot read JSON"):
        S.load(bad)


def test_violation_depth_and_signed_distances() -> None:
    box = {"type": "box", "center": [0.0, 0.0], "size": [2.0, 2.0], "yaw": 0.0}
    fp = [{"offset": [0.0, 0.0], "radius": 0.2}]
    assert S.violation_depth(fp, [box], 1.5, 0.0, 0.0) == 0.0
    assert S.violation_depth(fp, [box], 1.1, 0.0, 0.0) == pytest.approx(0.1)
    assert S.signed_distance([[0.0, 0.0]], box)[0] == pytest.approx(-1.0)
    seg = {"type": "segment", "a": [0.0, 0.0], "b": [1.0, 0.0]}
    assert S.signed_distance([[0.5, 0.3]], seg)[0] == pytest.approx(0.3)
    # The measured footprint's front circle reaches the hands 0.37 m ahead of the pelvis.
    g1, _ = S.resolve_footprint("g1_measured")
    wall = {"type": "box", "center": [1.6, 0.0], "size": [0.2, 2.0]}
    assert S.violation_depth(fp, [wall], 1.1, 0.0, 0.0) == 0.0
    assert S.violation_depth(g1, [wall], 1.1, 0.0, 0.0) > 0.0


# --- the simulator -----------------------------------------------------------------------------


@pytest.mark.sim
def test_walls_are_physical_and_their_contacts_counted(assets_dir: Path) -> None:
    from sim_client.sim import G1BatchSim
    from sim_client.world import build_model, wall_contacts, wall_geoms

    obstacles = [{"type": "box", "center": [0.25, 0.0], "size": [0.1, 1.0]},
                 {"type": "circle", "center": [3.0, 3.0], "radius": 0.2},
                 {"type": "segment", "a": [4.0, 0.0], "b": [4.0, 1.0]},
                 {"type": "polygon", "vertices": [[5, 0], [6, 0], [5.5, 1]]}]
    model = build_model(obstacles, assets_dir)
    walls = wall_geoms(model)
    assert walls.sum() == 4
    sim = G1BatchSim(1, assets_dir, model=model)
    sim.reset(0)
    seen = 0
    for _ in range(25):  # the hands (0.37 m ahead) are inside the box at x 0.2..0.3
        sim.step(np.zeros((1, 3)))
        seen += wall_contacts(model, sim.datas[0], walls)
    assert seen > 0


@pytest.mark.sim
def test_measured_footprint_matches_the_constant(assets_dir: Path) -> None:
    from sim_client import g1_constants as C
    from sim_client.world import measure_footprint

    m = measure_footprint(assets_dir, k=3, walk_s=2.0)
    got = np.array(m["circles"])
    assert np.abs(got - np.array(C.G1_MEASURED_FOOTPRINT)).max() <= 0.01
    assert m["extent"][1] > 0.3  # the hands are far ahead: the paper's 0.2 m circle misses them


# --- episodes against a live service -----------------------------------------------------------


def _start_server(store: Path) -> tuple[subprocess.Popen[bytes], str]:
    return spawn_server(store, {"OMP_NUM_THREADS": "1"})


def _stop(proc: subprocess.Popen[bytes]) -> None:
    stop_server(proc)


def _integrator_model(url: str, tmp: Path) -> str:
    """Fit the ``integrator`` kind (it needs a log to exist, not its content)."""
    rows = ["t,px,py,yaw,vx,vy,wz,cmd_vx,cmd_vy,cmd_wz,phase"]
    rows += [f"{0.02 * i:.2f},{0.006 * i:.4f},0,0,0.3,0,0,0.3,0,0,{(i % 40) / 40:.3f}"
             for i in range(500)]
    f = tmp / "syn.csv"
    f.write_text("\n".join(rows) + "\n")
    with f.open("rb") as fh:
        log_id = httpx.post(url + "/v1/logs", files={"file": ("syn.csv", fh, "text/csv")},
                            timeout=10).json()["id"]
    job = httpx.post(url + "/v1/fits", json={"logs": [log_id], "model": {"kind": "integrator"},
                                              "validation_fraction": 0}, timeout=10).json()
    for _ in range(100):
        j = httpx.get(url + f"/v1/jobs/{job['job_id']}", timeout=5).json()
        if j["status"] in ("succeeded", "failed"):
            break
        time.sleep(0.2)
    assert j["status"] == "succeeded", j
    return j["model_id"]


@pytest.fixture
def live(tmp_path: Path) -> Iterator[tuple[subprocess.Popen, str, str]]:
    """A fresh service (killable by the test) and an integrator model on it."""
    store = tmp_path / "store"
    store.mkdir()
    proc, url = _start_server(store)
    try:
        yield proc, url, _integrator_model(url, tmp_path)
    finally:
        _stop(proc)


@pytest.mark.sim
def test_corridor_episode_end_to_end(assets_dir: Path, live, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    from sim_client.cli import main

    _, url, model_id = live
    out = tmp_path / "ep"
    rc = main(["navigate", "--server", url, "--model", model_id, "--scenario", "corridor_70",
               "--seed", "0", "--out", str(out), "--assets", str(assets_dir)])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ("success", "time_s", "mean_violation", "max_violation", "contacts", "fell",
                "solve_ms_p50", "solve_ms_p99"):
        assert key in summary
    assert rc == 0 and summary["success"] and not summary["fell"]
    assert summary["time_s"] <= 10.0 and summary["contacts"] == 0
    saved = json.loads((out / "summary.json").read_text())
    assert saved["success"] and saved["incident_log"] == []
    traj = np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)
    assert len(traj) >= 100 and np.all(np.diff(traj["t"]) > 0)


@pytest.mark.sim
def test_server_killed_mid_episode_robot_stands(assets_dir: Path, live) -> None:
    from sim_client.navigate import NavConfig, SessionClient, SimRobot, run_episode, summarize

    proc, url, model_id = live
    sc = S.load("corridor_70")
    start, goal = sc.sample(0)
    robot = SimRobot(sc, start, 0, assets_dir)
    killed_at: list[float] = []

    class KillingSink:
        """Applies commands to the robot, and kills the server 2 s into the episode."""

        def apply(self, command: tuple[float, float, float], duration_s: float) -> None:
            robot.apply(command, duration_s)
            if not killed_at and robot.read().t >= 2.0:
                proc.kill()
                proc.wait(5)
                killed_at.append(robot.read().t)

    client = SessionClient(url)
    try:
        ep = run_episode(sc, NavConfig(model_id=model_id, give_up_s=2.0), client, robot,
                         KillingSink(), goal)
    finally:
        client.close()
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


# --- the loop with fakes (no simulator, no server): the two interfaces at work ------------------


class _Point:
    """A StateSource + CommandSink that integrates the command exactly (a kinematic robot)."""

    def __init__(self) -> None:
        self.t, self.x, self.y = 0.0, 0.7, 1.5
        self.applied: list[tuple[float, float, float]] = []

    def read(self):
        from sim_client.navigate import RobotState

        return RobotState(self.t, self.x, self.y, 0.0, 0.0, 0.0, 0.0, 0.0)

    def apply(self, command, duration_s: float) -> None:
        self.applied.append(command)
        self.x += command[0] * duration_s
        self.t += duration_s


class _FakeClient:
    def __init__(self, answers) -> None:
        self.answers = answers

    def create(self, body, timeout: float = 10.0) -> str:
        return "ses_fake"

    def step(self, session_id, state, timeout):
        a = self.answers(state)
        if isinstance(a, Exception):
            raise a
        return a

    def delete(self, session_id) -> None:
        pass


def test_loop_stands_on_relaxed_and_stops_on_rejection() -> None:
    from sim_client.client import ServiceError
    from sim_client.navigate import NavConfig, run_episode

    sc = S.load("corridor_70")

    def answers(state):
        ok = {"status": "optimal", "commands": [[0.5, 0.0, 0.0]], "solve_ms": 1.0}
        return {**ok, "status": "relaxed"} if 2.0 <= state["px"] < 2.1 else ok

    robot = _Point()
    ep = run_episode(sc, NavConfig(model_id="m"), _FakeClient(answers), robot, robot, (3.0, 1.5))
    # The fake robot stands forever once relaxed: the loop reports it stuck, having logged it.
    assert ep.summary["outcome"] == "stuck" and ep.incidents[0]["kind"] == "status"
    assert robot.applied[-1] == (0.0, 0.0, 0.0)

    robot = _Point()
    err = ServiceError("no collision-free path", 422, "no_path", "goal")
    ep = run_episode(sc, NavConfig(model_id="m"), _FakeClient(lambda s: err), robot, robot,
                     (3.0, 1.5))
    assert ep.summary["outcome"] == "rejected" and "no_path" in ep.incidents[0]["message"]


class _Timed(_Point):
    """A _Point that also records how long each command was held."""

    def __init__(self) -> None:
        super().__init__()
        self.held: list[tuple[tuple[float, float, float], float]] = []

    def apply(self, command, duration_s: float) -> None:
        self.held.append((command, duration_s))
        super().apply(command, duration_s)


@pytest.mark.parametrize("solve_s", [0.06, 0.3])  # whole 20 ms ticks
def test_latency_mode_keeps_the_old_command_while_the_service_computes(solve_s: float) -> None:
    """--latency: each answer's round trip is simulated on the previous command; an answer
    slower than the period is followed by the next request at once (no extra hold)."""
    from sim_client.navigate import NavConfig, run_episode

    sc = S.load("corridor_70")
    n = {"calls": 0}
    wall = [0.0]  # a fake wall clock: each answer takes exactly solve_s

    def answers(state):
        n["calls"] += 1
        wall[0] += solve_s
        return {"status": "optimal", "commands": [[0.1 * n["calls"], 0.0, 0.0]], "solve_ms": 1.0}

    robot = _Timed()
    cfg = NavConfig(model_id="m", replan_hz=5.0, latency=True, deadline_s=5.0)
    ep = run_episode(sc, cfg, _FakeClient(answers), robot, robot, (1.5, 1.5),
                     clock=lambda: wall[0])
    assert ep.summary["outcome"] == "goal_reached"
    held = robot.held
    assert held[0] == ((0.1, 0.0, 0.0), pytest.approx(0.2))  # the first answer is awaited
    if solve_s < 0.2:
        # each later pass: (previous command, the round trip), then (new, rest of the period)
        pairs = list(zip(held[1::2], held[2::2], strict=False))
        assert len(pairs) >= 3
        for (old, late), (new, rest) in pairs:
            assert old[0] < new[0] and late == pytest.approx(solve_s) and late + rest == \
                pytest.approx(0.2), held
    else:  # every later pass is one round trip on the previous command, nothing more
        assert len(held) == n["calls"] >= 3
        assert all(d == pytest.approx(solve_s) for _, d in held[1:]), held
