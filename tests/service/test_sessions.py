"""SessionManager: planning once, stepping along the path, warm starts, caps and idle expiry.

The model is a real (tiny) Koopman fit on synthetic walking data; the controller is the real
``service.mpc.controller.solve_mpc``.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import pytest

from service.errors import LimitExceeded, NotFound, PlanningError
from service.geometry import Box, Circle
from service.koopman.fitting import run_fit
from service.koopman.models import DynamicsModel
from service.koopman.spec import DatasetSpec, ModelSpec
from service.mpc.problem import FootprintCircle
from service.robot import (
    DEFAULT_SLOW_DISTANCE,
    DEFAULT_SLOW_FLOOR,
    DEFAULT_WEIGHT_YAW,
    PATH_CLEARANCE_EXTRA,
)
from service.sessions import SessionConfig, SessionManager, _advance
from tests.helpers import polyline_min_distance, synthetic_trajectory

BOUNDS = (0.0, 0.0, 4.0, 3.0)
OBSTACLE = Circle((2.0, 1.5), 0.4)
START = (0.5, 1.5)
GOAL = (3.5, 1.5)


@pytest.fixture(scope="module")
def model() -> DynamicsModel:
    trajs = [synthetic_trajectory(s, duration=30.0) for s in (1, 2)]
    spec = ModelSpec(kind="koopman", poly_degree=2, phase=False)
    return run_fit(trajs, spec, DatasetSpec(window=8, rollout_horizon=4)).model


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _config(model: DynamicsModel, **kw: Any) -> SessionConfig:
    base = {"model_id": "mdl_000000000001", "model": model, "bounds": BOUNDS, "goal": GOAL,
            "obstacles": (OBSTACLE,), "footprint": (FootprintCircle((0.0, 0.0), 0.2),),
            "horizon": 6, "resolution": 0.05}
    return SessionConfig(**{**base, **kw})


def _state(x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    return np.array([x, y, yaw, 0.0, 0.0, 0.0, np.nan])


def test_session_drives_to_the_goal_around_the_obstacle(model: DynamicsModel) -> None:
    mgr = SessionManager(4, 60.0)
    s = mgr.create(_config(model), start=START)
    assert s.waypoints is not None and len(s.waypoints) >= 3  # a detour around the circle
    state = _state(*START)
    dists, clearances, reached = [], [], False
    for _ in range(40):  # bounded: ~3.5 m at 0.4 m/s is ~18 steps of 0.5 s
        r = mgr.step(s.id, state)
        res = r.result
        assert res.status in ("optimal", "relaxed", "infeasible")
        assert res.commands.shape == (6, 3) and res.predicted.shape == (6, 3)
        dists.append(r.distance_to_goal)
        clearances.append(float(np.linalg.norm(state[:2] - OBSTACLE.center)) - 0.4 - 0.2)
        if r.goal_reached:
            reached = True
            break
        # the robot does what the model predicted for the first command
        state = np.array([*res.predicted[0], *res.commands[0], np.nan])
    assert reached, f"goal not reached; distances {np.round(dists, 2).tolist()}"
    assert dists[-1] < dists[0] - 2.0
    assert min(clearances) >= -1e-3  # the footprint never entered the obstacle
    sess = mgr.get(s.id)
    assert sess.steps == len(dists) and sess.goal_reached
    assert sess.warm_start is not None and sess.warm_start.shape == (6, 3)
    np.testing.assert_allclose(sess.last_command, res.commands[0])
    assert sess.progress > 0  # passed waypoints were dropped from the reference


def test_lazy_planning_from_the_first_state(model: DynamicsModel) -> None:
    mgr = SessionManager(4, 60.0)
    s = mgr.create(_config(model))
    assert s.waypoints is None
    r = mgr.step(s.id, _state(0.6, 1.2))
    np.testing.assert_allclose(r.waypoints[0], [0.6, 1.2])
    np.testing.assert_allclose(r.waypoints[-1], GOAL)
    assert mgr.get(s.id).waypoints is not None


def test_lazy_planning_blames_the_state(model: DynamicsModel) -> None:
    mgr = SessionManager(4, 60.0)
    s = mgr.create(_config(model))
    with pytest.raises(PlanningError) as err:
        mgr.step(s.id, _state(2.0, 1.6))  # inside the circle
    assert err.value.field == "state" and "inside obstacles[0]" in err.value.message


def test_create_with_a_blocked_start_makes_no_session(model: DynamicsModel) -> None:
    mgr = SessionManager(4, 60.0)
    with pytest.raises(PlanningError) as err:
        mgr.create(_config(model), start=(2.0, 1.5))
    assert err.value.field == "start" and len(mgr) == 0


def test_a_start_closer_than_the_clearance_is_led_away_not_refused(model: DynamicsModel
                                                                    ) -> None:
    """A recovery re-plan from a pose 0.1 m from the circle, clearance 0.2 (the footprint's
    half width): a session whose path first moves away from the circle (issue 13: before, 422
    no_path ended the episode)."""
    mgr = SessionManager(4, 60.0)
    start = (2.0 - 0.4 - 0.1, 1.5)
    s = mgr.create(_config(model), start=start)
    assert s.waypoints is not None
    np.testing.assert_allclose(s.waypoints[0], start)
    first = np.linspace(s.waypoints[0], s.waypoints[1], 50)
    gap = np.linalg.norm(first - OBSTACLE.center, axis=1) - 0.4
    assert np.all(gap >= 0.1 - 1e-6) and gap[-1] >= 0.2 - 1e-6
    np.testing.assert_allclose(s.waypoints[-1], GOAL)


def test_no_clearance_plans_wide_where_there_is_room_and_falls_back(model: DynamicsModel
                                                                     ) -> None:
    """Without ``clearance`` the path keeps half width + 0.1 m off the circle where the map has
    room; a gap narrower than that (but wider than twice the half width) gets the half width."""
    hw = 0.2
    assert _config(model).plan_clearances() == (*(hw + e for e in PATH_CLEARANCE_EXTRA), hw)
    assert _config(model, clearance=0.3).plan_clearances() == (0.3,)
    mgr = SessionManager(4, 60.0)
    s = mgr.create(_config(model), start=START)
    assert s.waypoints is not None
    assert polyline_min_distance([OBSTACLE], s.waypoints) >= hw + PATH_CLEARANCE_EXTRA[0] - 1e-6
    # a wall across the map with a 0.5 m gap: only the half width (2 x 0.2 < 0.5) passes
    wall = (Box((2.0, 0.6), (0.1, 1.2)), Box((2.0, 2.35), (0.1, 1.3)))
    s2 = mgr.create(_config(model, obstacles=wall), start=START)
    assert s2.waypoints is not None
    d = polyline_min_distance(list(wall), s2.waypoints)
    assert hw - 1e-6 <= d < hw + PATH_CLEARANCE_EXTRA[-1]


def test_cap_retry_after_and_idle_expiry(model: DynamicsModel) -> None:
    clock = Clock()
    mgr = SessionManager(2, 30.0, clock=clock)
    a = mgr.create(_config(model))
    clock.t += 10
    mgr.create(_config(model))
    with pytest.raises(LimitExceeded) as err:
        mgr.create(_config(model))
    assert err.value.retry_after == 20  # the oldest expires 30 s after its last access
    clock.t += 25  # a idle for 35 s: gone; b idle 25 s: kept
    with pytest.raises(NotFound):
        mgr.get(a.id)
    assert len(mgr) == 1
    mgr.create(_config(model))  # room again


def test_delete(model: DynamicsModel) -> None:
    mgr = SessionManager(2, 30.0)
    s = mgr.create(_config(model))
    mgr.delete(s.id)
    with pytest.raises(NotFound):
        mgr.get(s.id)
    with pytest.raises(NotFound):
        mgr.delete(s.id)
    with pytest.raises(NotFound):
        mgr.step("ses_nope", _state(*START))


def test_concurrent_steps_of_one_session_are_serialised(model: DynamicsModel) -> None:
    mgr = SessionManager(2, 30.0)
    s = mgr.create(_config(model), start=START)
    errors: list[BaseException] = []

    def run() -> None:
        try:
            mgr.step(s.id, _state(*START))
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=run) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors and mgr.get(s.id).steps == 3


def test_advance_only_moves_forward() -> None:
    wps = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    assert _advance(wps, 0, np.array([0.5, 0.1])) == 0
    assert _advance(wps, 0, np.array([2.1, 1.0])) == 1
    # near the start again (the path doubles back), but progress never goes backwards
    assert _advance(wps, 2, np.array([0.2, 0.1])) == 2
    assert _advance(wps, 5, np.array([0.0, 2.0])) == 2  # never past the last segment


def _square(side: float, laps: int, origin: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """A closed square loop (counter-clockwise from ``origin``), ``laps`` times."""
    corners = np.array([[0, 0], [side, 0], [side, side], [0, side]], float) + origin
    return np.vstack([np.tile(corners, (laps, 1)), corners[:1]])


def test_path_session_drives_every_lap_of_a_closed_loop(model: DynamicsModel) -> None:
    """A given path is followed as it is: the goal (= the start of a closed loop) is reached only
    after the last lap, and progress never skips to a later lap at the shared corners."""
    path = _square(1.5, 2)
    cfg = _config(model, bounds=None, obstacles=(), path=tuple(map(tuple, path)),
                  goal=tuple(path[-1]), horizon=4)
    mgr = SessionManager(4, 60.0)
    s = mgr.create(cfg)
    np.testing.assert_array_equal(s.waypoints, path)
    state = _state(0.0, 0.0)
    remaining, progress, reached = [], [], False
    for _ in range(120):  # bounded: 12 m at 0.4 m/s is 60 steps of 0.5 s
        r = mgr.step(s.id, state)
        remaining.append(r.path_remaining)
        progress.append(mgr.get(s.id).progress)
        if r.goal_reached:
            reached = True
            break
        res = r.result
        state = np.array([*res.predicted[0], *res.commands[0], np.nan])
    assert remaining[0] == pytest.approx(12.0, abs=0.05)  # at the start, not at the goal
    assert reached, f"not reached; remaining {np.round(remaining, 1).tolist()}"
    assert len(remaining) >= 25  # the whole 12 m was driven (at most ~0.3 m per step)
    assert np.all(np.diff(progress) >= 0) and progress[-1] == len(path) - 2
    # a later lap's identical segments were never picked ahead of the current lap
    assert np.all(np.diff(progress) <= 1)
    assert np.all(np.diff(remaining) < 0.05)  # remaining path only shrinks (small jitter)


def test_window_end_keeps_two_points_and_the_reach() -> None:
    from service.sessions import _arc, _window_end

    arc = _arc(_square(1.0, 3))  # vertices every 1 m, 12 m
    assert _window_end(arc, 0, 2.5) == 4  # vertices 0..2 within 2.5 m, plus the next one
    assert _window_end(arc, 11, 2.5) == 13  # the end of the path
    assert _window_end(arc, 5, 0.0) == 7  # at least one segment


def test_the_session_heading_weight_reaches_the_mpc(model: DynamicsModel) -> None:
    """A session's MPC requests carry its ``weight_yaw``, DEFAULT_WEIGHT_YAW unless given; the
    answers differ with it (the path leaves the start at a right angle to the robot)."""
    mgr = SessionManager(4, 60.0)
    ours = _config(model, obstacles=(), goal=(0.5, 2.5))
    assert ours.weight_yaw == DEFAULT_WEIGHT_YAW and DEFAULT_WEIGHT_YAW != 1.0
    answers = []
    for cfg in (ours, _config(model, obstacles=(), goal=(0.5, 2.5), weight_yaw=1.0)):
        s = mgr.create(cfg, start=START)
        answers.append(mgr.step(s.id, _state(*START)).result)
        assert mgr.static_request(mgr.get(s.id).config)["weight_yaw"] == cfg.weight_yaw
    assert not np.allclose(answers[0].commands, answers[1].commands)


def test_the_session_speed_limit_near_walls_reaches_the_mpc(model: DynamicsModel) -> None:
    """A session's MPC requests carry its ``slow_distance`` / ``slow_floor``, the service's
    defaults unless given."""
    mgr = SessionManager(4, 60.0)
    for cfg, want in ((_config(model), (DEFAULT_SLOW_DISTANCE, DEFAULT_SLOW_FLOOR)),
                      (_config(model, slow_distance=0.0, slow_floor=(0.7, 0.5, 0.5)),
                       (0.0, (0.7, 0.5, 0.5)))):
        s = mgr.create(cfg, start=START)
        req = mgr.static_request(mgr.get(s.id).config)
        assert (req["slow_distance"], req["slow_floor"]) == want
    assert DEFAULT_SLOW_DISTANCE > 0


def test_a_slow_step_sends_the_next_one_to_a_thread(model: DynamicsModel) -> None:
    """try_step_now (the HTTP route's step on the event loop) steps a planned session whose
    last tick took at most loop_step_s, and hands the next tick of a slower one to the caller's
    worker thread (None) until a tick is fast again; unplanned sessions always go to a thread.
    Each tick's time is the controller's own, measured in advance (planning excluded)."""
    mgr = SessionManager(2, 30.0, loop_step_s=0.05)
    s = mgr.create(_config(model))  # no start: planned on the first tick
    assert mgr.try_step_now(s.id, _state(*START)) is None and mgr.get(s.id).steps == 0
    mgr.step(s.id, _state(*START))
    sess = mgr.get(s.id)
    assert 0.0 < sess.last_step_s < 0.05  # the tiny model: a few ms
    r = mgr.try_step_now(s.id, _state(*START))
    assert r is not None and sess.steps == 2
    sess.last_step_s = 0.051  # as if the last tick had been slow
    assert mgr.try_step_now(s.id, _state(*START)) is None and sess.steps == 2
    mgr.step(s.id, _state(*START))  # the worker thread's tick: fast again
    assert sess.last_step_s < 0.05 and mgr.try_step_now(s.id, _state(*START)) is not None
    # 0: every tick in a thread
    zero = SessionManager(2, 30.0, loop_step_s=0.0)
    z = zero.create(_config(model), start=START)
    zero.step(z.id, _state(*START))
    assert zero.try_step_now(z.id, _state(*START)) is None


def test_later_ticks_check_only_the_tick_fields(model: DynamicsModel,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """A session's first tick validates the whole MPC request; later ticks only the fields a
    tick changes (what begin_tick returns is controller.TICK_FIELDS), with the same answers;
    a bad tick field is still refused naming it."""
    from service.errors import InvalidInput
    from service.mpc import controller

    calls: list[str] = []

    def counted(check: Any) -> Any:
        def run(req: Any) -> None:
            calls.append(check.__name__)
            check(req)
        run.__name__ = check.__name__
        return run

    monkeypatch.setattr(controller, "_CHECKS", tuple(counted(c) for c in controller._CHECKS))
    monkeypatch.setattr(controller, "_TICK_CHECKS",
                        tuple(counted(c) for c in controller._TICK_CHECKS))
    mgr, ref = SessionManager(4, 60.0), SessionManager(4, 60.0)
    s, r = mgr.create(_config(model), start=START), ref.create(_config(model), start=START)
    assert set(mgr.begin_tick(mgr.get(s.id), _state(*START))) <= set(controller.TICK_FIELDS)
    mgr.get(s.id).progress = 0
    first = mgr.step(s.id, _state(*START))
    assert "_check_weights" in calls and "_check_footprint_and_obstacles" in calls
    calls.clear()
    second = mgr.step(s.id, _state(0.6, 1.5))
    assert calls == [c.__name__ for c in controller._TICK_CHECKS]
    # the same answers as a manager whose every tick is validated in full
    ref.get(r.id).constants_checked = False
    np.testing.assert_array_equal(first.result.commands,
                                  ref.step(r.id, _state(*START)).result.commands)
    ref.get(r.id).constants_checked = False
    np.testing.assert_array_equal(second.result.commands,
                                  ref.step(r.id, _state(0.6, 1.5)).result.commands)
    with pytest.raises(InvalidInput) as e:
        mgr.step(s.id, np.array([0.6, 1.5, np.inf, 0.0, 0.0, 0.0, np.nan]))
    assert e.value.field == "state"
