"""The navigation loop with fakes (no simulator, no server): its interfaces at work."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from sim_client.client import ServiceError, ServiceUnavailable
from sim_client.nav import scenarios as S
from sim_client.nav.loop import Command, NavConfig, RobotState, run_episode

Answer = dict[str, Any] | Exception


class _Point:
    """A StateSource + CommandSink that integrates the command exactly (a kinematic robot)."""

    def __init__(self) -> None:
        self.t, self.x, self.y = 0.0, 0.7, 1.5
        self.applied: list[Command] = []

    def read(self) -> RobotState:
        return RobotState(self.t, self.x, self.y, 0.0, 0.0, 0.0, 0.0, 0.0)

    def apply(self, command: Command, duration_s: float) -> None:
        self.applied.append(command)
        self.x += command[0] * duration_s
        self.t += duration_s


class _FakeClient:
    """The loop's :class:`~sim_client.nav.loop.SessionAPI`: each step answers ``answers(state)``
    (raised when it is an exception)."""

    def __init__(self, answers: Callable[[dict[str, float | None]], Answer]) -> None:
        self.answers = answers

    def create_session(self, body: dict[str, Any], timeout: float = 10.0) -> str:
        return "ses_fake"

    def step(self, session_id: str, state: dict[str, float | None],
             timeout: float) -> dict[str, Any]:
        a = self.answers(state)
        if isinstance(a, Exception):
            raise a
        return a

    def delete_session(self, session_id: str) -> None:
        pass


def test_loop_stands_on_relaxed_and_stops_on_rejection() -> None:
    sc = S.load("corridor_70")

    def answers(state: dict[str, Any]) -> Answer:
        ok = {"status": "optimal", "commands": [[0.5, 0.0, 0.0]], "solve_ms": 1.0}
        return {**ok, "status": "relaxed"} if 2.0 <= state["px"] < 2.1 else ok

    robot = _Point()
    ep = run_episode(sc, NavConfig(model_id="m", max_recoveries=0), _FakeClient(answers), robot,
                     robot, (3.0, 1.5))
    # The fake robot stands forever once relaxed: without recoveries the loop reports it
    # stuck, having logged it.
    assert ep.summary["outcome"] == "stuck" and ep.incidents[0]["kind"] == "status"
    assert robot.applied[-1] == (0.0, 0.0, 0.0)
    assert ep.summary["recoveries"] == 0

    robot = _Point()
    err = ServiceError("no collision-free path", 422, "no_path", "goal")
    ep = run_episode(sc, NavConfig(model_id="m"), _FakeClient(lambda s: err), robot, robot,
                     (3.0, 1.5))
    assert ep.summary["outcome"] == "rejected" and "no_path" in ep.incidents[0]["message"]


class _Timed(_Point):
    """A _Point that also records how long each command was held."""

    def __init__(self) -> None:
        super().__init__()
        self.held: list[tuple[Command, float]] = []

    def apply(self, command: Command, duration_s: float) -> None:
        self.held.append((command, duration_s))
        super().apply(command, duration_s)


@pytest.mark.parametrize("solve_s", [0.06, 0.3])  # whole 20 ms ticks
def test_latency_mode_keeps_the_old_command_while_the_service_computes(solve_s: float) -> None:
    """--latency: each answer's round trip is simulated on the previous command; an answer
    slower than the period is followed by the next request at once (no extra hold)."""
    sc = S.load("corridor_70")
    n = {"calls": 0}
    wall = [0.0]  # a fake wall clock: each answer takes exactly solve_s

    def answers(state: dict[str, Any]) -> Answer:
        n["calls"] += 1
        wall[0] += solve_s
        return {"status": "optimal", "commands": [[0.1 * n["calls"], 0.0, 0.0]], "solve_ms": 1.0}

    robot = _Timed()
    cfg = NavConfig(model_id="m", replan_hz=5.0, latency=True, deadline_s=5.0)
    ep = run_episode(sc, cfg, _FakeClient(answers), robot, robot, (1.5, 1.5),
                     clock=lambda: wall[0])
    assert ep.summary["outcome"] == "goal_reached"
    held = robot.held
    # the first answer is awaited
    assert held[0][0] == (0.1, 0.0, 0.0) and held[0][1] == pytest.approx(0.2)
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


class _Sessions(_FakeClient):
    """A fake client that counts the sessions it opens and deletes."""

    def __init__(self, answers: Callable[[dict[str, float | None]], Answer]) -> None:
        super().__init__(answers)
        self.created: list[dict[str, Any]] = []
        self.deleted = 0

    def create_session(self, body: dict[str, Any], timeout: float = 10.0) -> str:
        self.created.append(body)
        return f"ses_{len(self.created)}"

    def delete_session(self, session_id: str) -> None:
        self.deleted += 1


def test_no_progress_backs_off_and_replans_from_the_current_pose() -> None:
    """A robot held at x = 2.0 (relaxed answers there; path_remaining stops falling) is
    recovered: after recover_s it backs off 0.15 m (the corridor_70 map leaves room behind),
    a fresh session is opened from where it stands, and after max_recoveries it ends stuck."""
    sc = S.load("corridor_70")

    def answers(state: dict[str, Any]) -> Answer:
        rem = 3.0 - float(state["px"])
        if state["px"] >= 2.0:
            return {"status": "relaxed", "commands": [[0.0, 0.0, 0.0]], "path_remaining": rem}
        return {"status": "optimal", "commands": [[0.5, 0.0, 0.0]], "path_remaining": rem}

    robot = _Point()
    client = _Sessions(answers)
    cfg = NavConfig(model_id="m", max_recoveries=2, stuck_s=3.0)
    sc30 = S.Scenario(**{**sc.__dict__, "time_limit_s": 30.0})
    ep = run_episode(sc30, cfg, client, robot, robot, (3.0, 1.5))
    rec = [i for i in ep.incidents if i["kind"] == "recovery"]
    assert ep.summary["recoveries"] == 2 == len(rec)
    assert all("back off 0.15 m" in i["action"] for i in rec)
    assert (-0.2, 0.0, 0.0) in robot.applied  # the back-off command
    # one session at the start and one re-plan per recovery, each from the pose then
    assert len(client.created) == 3 and client.deleted == 3
    assert client.created[1]["start"][0] == pytest.approx(2.0 - 0.15, abs=0.06)
    # each re-plan follows the path 0.75x as fast as the session before it
    assert [b["speed"] for b in client.created] == pytest.approx(
        [sc.speed, 0.75 * sc.speed, 0.75**2 * sc.speed])
    assert f"at {0.75 * sc.speed:.3g} m/s" in rec[0]["action"]
    # recoveries exhausted: the no-progress rule hands over to stuck
    assert ep.summary["outcome"] == "stuck"


def test_no_back_off_where_the_map_leaves_no_room() -> None:
    """A wall just behind the footprint: the recovery re-plans without backing off."""
    sc = S.load("corridor_70")
    wall = {"type": "box", "center": [0.7 - 0.3 - 0.05, 1.5], "size": [0.1, 1.0]}
    sc = S.Scenario(**{**sc.__dict__, "obstacles": [*sc.obstacles, wall],
                       "footprint": [{"offset": [0.0, 0.0], "radius": 0.25}]})
    robot = _Point()
    client = _Sessions(lambda s: {"status": "relaxed", "commands": [[0, 0, 0]],
                                  "path_remaining": 2.0})
    ep = run_episode(sc, NavConfig(model_id="m", max_recoveries=1, margin=0.02), client, robot,
                     robot, (3.0, 1.5))
    [rec] = [i for i in ep.incidents if i["kind"] == "recovery"]
    assert rec["action"].startswith("no room behind")
    assert all(c[0] >= 0 for c in robot.applied) and len(client.created) == 2


class _Narrow(_Sessions):
    """Sessions that answer ``no_path`` above a clearance (a map this narrow), or always
    ``other`` when given (an error that is not about the clearance)."""

    def __init__(self, widest: float, other: ServiceError | None = None) -> None:
        super().__init__(lambda s: {"status": "optimal", "commands": [[0.5, 0.0, 0.0]],
                                    "solve_ms": 1.0})
        self.widest, self.other = widest, other
        self.tried: list[float] = []

    def create_session(self, body: dict[str, Any], timeout: float = 10.0) -> str:
        self.tried.append(body["clearance"])
        if self.other is not None:
            raise self.other
        if body["clearance"] > self.widest + 1e-9:
            raise ServiceError("no collision-free path", 422, "no_path", "goal")
        return super().create_session(body, timeout)


@pytest.mark.parametrize(("widest_extra", "used_extra", "tries"),
                         [(1.0, 0.1, 1), (0.07, 0.05, 2), (0.02, 0.0, 3)])
def test_session_takes_the_widest_path_clearance_that_has_a_path(
        widest_extra: float, used_extra: float, tries: int) -> None:
    """The A* clearance is the half width + 0.1, else + 0.05, else the half width: the first
    that the service can plan with; the summary says which one the episode used."""
    sc = S.load("corridor_70").with_footprint("g1_measured")
    hw = S.half_width(sc.footprint)
    assert hw == pytest.approx(0.194)
    client = _Narrow(hw + widest_extra)
    robot = _Point()
    ep = run_episode(sc, NavConfig(model_id="m"), client, robot, robot, (1.5, 1.5))
    assert ep.summary["outcome"] == "goal_reached"
    assert client.tried == pytest.approx([hw + e for e in (0.1, 0.05, 0.0)][:tries])
    assert ep.summary["path_clearance"] == pytest.approx(hw + used_extra)


def test_path_clearance_fallback_only_on_no_path() -> None:
    """Another error (a bad model id) is not retried at a narrower clearance; () plans at the
    half width only."""
    sc = S.load("corridor_70").with_footprint("g1_measured")
    client = _Narrow(1.0, ServiceError("no such model", 404, "not_found", "model_id"))
    robot = _Point()
    run_episode(sc, NavConfig(model_id="m", max_recoveries=0, give_up_s=0.5), client, robot,
                robot, (3.0, 1.5))
    assert client.tried and all(c == pytest.approx(client.tried[0]) for c in client.tried)
    assert client.tried[0] == pytest.approx(S.half_width(sc.footprint) + 0.1)
    client = _Narrow(1.0)
    robot = _Point()
    run_episode(sc, NavConfig(model_id="m", path_clearance_extra=()), client, robot, robot,
                (1.5, 1.5))
    assert client.tried == [pytest.approx(S.half_width(sc.footprint))]


def test_substeps_are_sent_only_when_given() -> None:
    """``--substeps`` reaches the session body; left out, the service's default applies."""
    from sim_client.nav.loop import session_body

    sc = S.load("corridor_70").with_footprint("g1_measured")
    assert "substeps" not in session_body(sc, NavConfig(model_id="m"), (0.5, 0.5), (1.5, 1.5))
    body = session_body(sc, NavConfig(model_id="m", substeps=0), (0.5, 0.5), (1.5, 1.5))
    assert body["substeps"] == 0


def test_weight_yaw_is_sent_only_when_given() -> None:
    """``--weight-yaw`` reaches the session body; left out, the service's default applies."""
    from sim_client.nav.loop import session_body

    sc = S.load("corridor_70").with_footprint("g1_measured")
    assert "weight_yaw" not in session_body(sc, NavConfig(model_id="m"), (0.5, 0.5), (1.5, 1.5))
    body = session_body(sc, NavConfig(model_id="m", weight_yaw=1.0), (0.5, 0.5), (1.5, 1.5))
    assert body["weight_yaw"] == 1.0


def test_slow_distance_is_sent_only_when_given() -> None:
    """``--slow-distance`` reaches the session body (0 too: it switches the limit off); left
    out, the service's default applies."""
    from sim_client.nav.loop import session_body

    sc = S.load("corridor_70").with_footprint("g1_measured")
    assert "slow_distance" not in session_body(sc, NavConfig(model_id="m"), (0.5, 0.5),
                                               (1.5, 1.5))
    body = session_body(sc, NavConfig(model_id="m", slow_distance=0.0), (0.5, 0.5), (1.5, 1.5))
    assert body["slow_distance"] == 0.0


@pytest.mark.parametrize(("on_relaxed", "violation", "follows"), [
    ("within_margin", 0.01, True),    # the predicted body still clears the walls
    ("within_margin", 0.02, True),    # exactly the margin
    ("within_margin", 0.03, False),   # the predicted body would touch: stand
    ("within_margin", None, False),   # no violation reported: stand
    ("stand", 0.0, False),
    ("follow", 0.5, True),
])
def test_relaxed_answers_are_followed_as_on_relaxed_says(
        on_relaxed: str, violation: float | None, follows: bool) -> None:
    """The first relaxed answer (at x >= 1.0) decides the command held next: its own first
    command (0.3 m/s) when followed, zero when the loop stands."""
    sc = S.load("corridor_70")

    def answers(state: dict[str, Any]) -> Answer:
        if state["px"] < 1.0:
            return {"status": "optimal", "commands": [[0.5, 0.0, 0.0]]}
        return {"status": "relaxed", "commands": [[0.3, 0.0, 0.0]], "violation": violation}

    robot = _Point()
    cfg = NavConfig(model_id="m", margin=0.02, on_relaxed=on_relaxed, max_recoveries=0)
    ep = run_episode(sc, cfg, _FakeClient(answers), robot, robot, (1.3, 1.5))
    first = next(i for i, c in enumerate(robot.applied) if c != (0.5, 0.0, 0.0))
    assert robot.applied[first] == ((0.3, 0.0, 0.0) if follows else (0.0, 0.0, 0.0))
    assert (ep.summary["outcome"] == "goal_reached") == follows
    assert any(i["kind"] == "status" for i in ep.incidents) != follows


def test_infeasible_answers_are_never_followed() -> None:
    sc = S.load("corridor_70")
    robot = _Point()
    client = _FakeClient(lambda s: {"status": "infeasible", "commands": [[0.4, 0.0, 0.0]],
                                    "violation": 0.0})
    ep = run_episode(sc, NavConfig(model_id="m", on_relaxed="follow", max_recoveries=0), client,
                     robot, robot, (3.0, 1.5))
    assert set(robot.applied) == {(0.0, 0.0, 0.0)} and ep.summary["outcome"] == "stuck"


def test_an_unknown_on_relaxed_is_refused() -> None:
    with pytest.raises(ValueError, match="on_relaxed must be one of within_margin"):
        NavConfig(model_id="m", on_relaxed="walk")


class _Planar(_Point):
    """A _Point that also integrates the lateral command (heading 0: body = world)."""

    def __init__(self, x: float, y: float) -> None:
        super().__init__()
        self.x, self.y = x, y

    def apply(self, command: Command, duration_s: float) -> None:
        self.y += command[1] * duration_s
        super().apply(command, duration_s)


@pytest.mark.parametrize(("y", "max_escapes", "escapes"), [
    (1.36, 10, True),    # 1 cm from the wall at y = 1.15: inside the 2 cm margin
    (1.36, 0, False),    # escapes switched off: it stands there
    (1.50, 10, False),   # the corridor's middle: outside the margin, standing is safe
])
def test_a_refused_relaxed_answer_inside_the_margin_steps_away_from_the_wall(
        y: float, max_escapes: int, escapes: bool) -> None:
    """corridor_70 (walls at y = 1.15 and 1.85 for 1.8 <= x <= 2.8, the paper's 0.2 m circle):
    every answer is relaxed beyond the margin. Inside the margin the loop steps escape_m
    straight away from the near wall (body +y: the direction whose end clears the walls most),
    once: from there standing keeps the margin."""
    from sim_client.nav.scenarios import clearance

    sc = S.load("corridor_70")
    answers = lambda s: {"status": "relaxed", "commands": [[0.5, 0.0, 0.0]],  # noqa: E731
                         "violation": 0.05}
    robot = _Planar(2.3, y)
    before = clearance(sc.footprint, sc.obstacles, robot.x, robot.y, 0.0)
    cfg = NavConfig(model_id="m", margin=0.02, max_recoveries=0, max_escapes=max_escapes)
    ep = run_episode(sc, cfg, _FakeClient(answers), robot, robot, (4.0, 1.5))
    kinds = [i["kind"] for i in ep.incidents]
    assert kinds.count("escape") == (1 if escapes else 0), ep.incidents
    assert robot.x == pytest.approx(2.3)  # never followed the relaxed answers
    if escapes:
        assert robot.applied[0] == pytest.approx((0.0, cfg.escape_speed, 0.0))
        assert robot.y == pytest.approx(y + cfg.escape_m)
        after = clearance(sc.footprint, sc.obstacles, robot.x, robot.y, 0.0)
        assert after >= cfg.margin > before
    else:
        assert robot.y == y and set(robot.applied) == {(0.0, 0.0, 0.0)}
    assert ep.summary["outcome"] == "stuck"


def test_max_escapes_reaches_the_loop_from_every_command() -> None:
    """--max-escapes and --slow-distance parse on navigate, bench-nav and relay (0 allowed,
    negatives refused by argparse with the flag's name), and a negative NavConfig is
    refused."""
    from sim_client.cli import build_parser

    p = build_parser()
    for cmd in (["navigate", "--server", "u", "--model", "m", "--scenario", "corridor_70"],
                ["bench-nav", "--server", "u", "--out", "o"],
                ["relay", "--server", "u", "--model", "m", "--scenario", "corridor_70"]):
        assert p.parse_args(cmd).max_escapes == 10, cmd
        assert p.parse_args([*cmd, "--max-escapes", "0"]).max_escapes == 0
        with pytest.raises(SystemExit):
            p.parse_args([*cmd, "--max-escapes", "-1"])
        assert p.parse_args(cmd).slow_distance is None  # the service's default
        assert p.parse_args([*cmd, "--slow-distance", "0"]).slow_distance == 0.0
        for bad in ("-0.1", "nan", "x"):
            with pytest.raises(SystemExit):
                p.parse_args([*cmd, "--slow-distance", bad])
    with pytest.raises(ValueError, match="max_escapes must be >= 0"):
        NavConfig(model_id="m", max_escapes=-1)



class _Stalling(_FakeClient):
    """A service that stops answering for ``stall_s`` seconds of ``clock`` once the robot
    passes x = 1.0: each request then times out, spending its deadline (``spend``)."""

    def __init__(self, stall_s: float, clock: Callable[[], float],
                 spend: Callable[[float], None]) -> None:
        super().__init__(lambda s: {"status": "optimal", "commands": [[0.5, 0.0, 0.0]],
                                    "solve_ms": 1.0})
        self.stall_s, self.clock, self.spend = stall_s, clock, spend
        self.stall_end: float | None = None
        self.failed = 0

    def step(self, session_id: str, state: dict[str, float | None],
             timeout: float) -> dict[str, Any]:
        x = state["px"]
        assert isinstance(x, float)
        if self.stall_end is None and x >= 1.0:
            self.stall_end = self.clock() + self.stall_s
        if self.stall_end is not None and self.clock() < self.stall_end:
            self.spend(timeout)
            self.failed += 1
            raise ServiceUnavailable(f"no answer in {timeout} s")
        return super().step(session_id, state, timeout)


@pytest.mark.parametrize(("stall_s", "outcome"), [(2.0, "goal_reached"),
                                                  (3.5, "service_unavailable")])
def test_a_stalled_service_is_waited_for_in_wall_time(stall_s: float, outcome: str) -> None:
    """The fake robot stands in no wall time (as a simulator does, many times faster than
    real time); the loop still retries and gives up on the wall clock's schedule. A 2 s stall
    is waited out: on the robot's clock alone the retries (0.1, 0.3, 0.7, 1.5, 2.5 s) came after
    0.25 s of wall time each and the loop gave up 1.5 s into the stall. A 3.5 s stall ends the
    episode, no earlier than give_up_s of wall time after the last answer."""
    sc = S.load("corridor_70")
    wall = [0.0]
    slept: list[float] = []

    def spend(dt: float) -> None:
        wall[0] += dt

    def sleep(dt: float) -> None:
        slept.append(dt)
        spend(dt)

    client = _Stalling(stall_s, lambda: wall[0], spend)
    robot = _Point()
    cfg = NavConfig(model_id="m", max_recoveries=0, stuck_s=100.0)
    ep = run_episode(sc, cfg, client, robot, robot, (3.0, 1.5), clock=lambda: wall[0],
                     sleep=sleep)
    assert ep.summary["outcome"] == outcome
    kinds = [i["kind"] for i in ep.incidents]
    assert kinds.count("unavailable") == client.failed >= 5 and slept
    assert client.stall_end is not None
    if outcome == "goal_reached":
        assert "give_up" not in kinds
    else:
        assert kinds[-1] == "give_up"
        assert wall[0] - (client.stall_end - stall_s) >= cfg.give_up_s - 1e-9


def test_a_robot_on_the_wall_clock_never_sleeps() -> None:
    """Where the robot's time is the wall clock (the relay: a timeout takes the robot's time
    too), the pacing adds nothing, and the same 2 s stall is waited out."""
    sc = S.load("corridor_70")
    robot = _Point()
    slept: list[float] = []

    def spend(dt: float) -> None:
        robot.t += dt

    client = _Stalling(2.0, lambda: robot.t, spend)
    ep = run_episode(sc, NavConfig(model_id="m", max_recoveries=0, stuck_s=100.0), client,
                     robot, robot, (3.0, 1.5), clock=lambda: robot.t, sleep=slept.append)
    assert ep.summary["outcome"] == "goal_reached" and client.failed >= 3
    assert not slept
