"""/v1/plan, /v1/mpc and /v1/sessions against a real uvicorn server on 127.0.0.1.

One server (``KOOPNAV_MAX_SESSIONS=3``) and one Koopman model fitted through the API, shared by
the module; every test deletes the sessions it opens.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest

from service.geometry import Box, Circle, signed_distance
from service.robot import (
    DEFAULT_MARGIN,
    DEFAULT_SLOW_DISTANCE,
    DEFAULT_SLOW_FLOOR,
    DEFAULT_WEIGHT_YAW,
)
from tests.helpers import (
    MAZE_BOUNDS,
    MAZE_GOAL,
    MAZE_START,
    fit_over_http,
    maze,
    obstacle_json,
    polyline_min_distance,
    running_server,
)

MAX_SESSIONS = 3
U_MAX = np.array([0.8, 0.3, 0.8])  # the controller's default command box
STATE0 = {"px": 0.0, "py": 0.0, "yaw": 0.0, "vx": 0.0, "vy": 0.0, "wz": 0.0, "phase": 0.0}


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[httpx.Client]:
    env = {"KOOPNAV_MAX_SESSIONS": str(MAX_SESSIONS)}
    with (
        running_server(tmp_path_factory.mktemp("store"), env) as base,
        httpx.Client(base_url=base, timeout=60) as c,
    ):
        yield c


@pytest.fixture(scope="module")
def model_id(client: httpx.Client) -> str:
    return fit_over_http(client, {"kind": "koopman"})


def _detail(r: httpx.Response) -> dict[str, Any]:
    return r.json()["detail"]


# ---------------------------------------------------------------- plan


def _plan_body(**kw: Any) -> dict[str, Any]:
    body = {"bounds": list(MAZE_BOUNDS), "obstacles": [obstacle_json(o) for o in maze()],
            "start": list(MAZE_START), "goal": list(MAZE_GOAL), "clearance": 0.25,
            "resolution": 0.05}
    return {**body, **kw}


def test_plan_through_the_maze(client: httpx.Client) -> None:
    r = client.post("/v1/plan", json=_plan_body())
    assert r.status_code == 200, r.text
    wps = np.asarray(r.json()["waypoints"])
    assert wps.shape[1] == 2 and len(wps) >= 3
    np.testing.assert_allclose(wps[[0, -1]], [MAZE_START, MAZE_GOAL])
    assert r.json()["length"] > np.hypot(4, 2)
    assert polyline_min_distance(maze(), wps) >= 0.25 - 0.025


def test_plan_closed_maze_is_422(client: httpx.Client) -> None:
    body = _plan_body(obstacles=[obstacle_json(o) for o in maze(closed=True)])
    r = client.post("/v1/plan", json=body)
    assert r.status_code == 422
    assert _detail(r)["code"] == "no_path" and "no collision-free path" in _detail(r)["message"]
    r = client.post("/v1/plan", json=_plan_body(start=[2.0, 1.0]))  # inside the first wall
    assert r.status_code == 422 and _detail(r)["field"] == "start"


@pytest.mark.parametrize(
    ("obstacle", "field"),
    [
        ({"type": "circle", "center": [1, 1], "radius": -1}, "obstacles[1].radius"),
        ({"type": "circle", "center": [1], "radius": 1}, "obstacles[1].center"),
        ({"type": "box", "center": [1, 1], "size": [1, 0]}, "obstacles[1].size[1]"),
        ({"type": "polygon", "vertices": [[0, 0], [2, 0], [1, 0.2], [2, 2], [0, 2]]},
         "obstacles[1].vertices"),
        ({"type": "segment", "a": [1, 1], "b": [1, 1]}, "obstacles[1].b"),
        ({"type": "triangle", "center": [1, 1]}, "obstacles[1]"),
        ({"type": "circle", "center": [1, 1], "radius": 1, "colour": "red"},
         "obstacles[1].colour"),
    ],
)
def test_bad_obstacles_name_the_field(
    client: httpx.Client, obstacle: dict[str, Any], field: str
) -> None:
    body = _plan_body(obstacles=[obstacle_json(maze()[0]), obstacle])
    r = client.post("/v1/plan", json=body)
    assert r.status_code == 422, r.text
    assert _detail(r)["field"] == field, _detail(r)


def test_plan_grid_cap_names_the_resolution(client: httpx.Client) -> None:
    body = _plan_body(bounds=[0, 0, 200, 200], obstacles=[], goal=[150, 150])
    r = client.post("/v1/plan", json={**body, "resolution": 0.01})
    assert r.status_code == 422 and _detail(r)["field"] == "resolution"


# ---------------------------------------------------------------- mpc


def _mpc_body(model_id: str, **kw: Any) -> dict[str, Any]:
    body = {"model_id": model_id, "state": STATE0, "reference": [[0, 0], [3, 0]],
            "horizon": 8, "speed": 0.4}
    return {**body, **kw}


def test_mpc_keeps_clear_of_a_circle(client: httpx.Client, model_id: str) -> None:
    circle = Circle((1.0, 0.05), 0.3)
    body = _mpc_body(model_id, obstacles=[obstacle_json(circle)],
                     footprint=[{"offset": [0, 0], "radius": 0.2}])
    r = client.post("/v1/mpc", json=body)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["status"] == "optimal", out
    cmds, pred = np.asarray(out["commands"]), np.asarray(out["predicted"])
    assert cmds.shape == (8, 3) and pred.shape == (8, 3)
    assert np.all(np.abs(cmds) <= U_MAX + 1e-6)
    gap = np.linalg.norm(pred[:, :2] - circle.center, axis=1) - circle.radius
    assert np.all(gap >= 0.2 - 1e-3), gap
    assert out["min_clearance"] >= -1e-3
    assert out["solve_ms"] >= 0 and out["iterations"] >= 1
    assert pred[-1, 0] > 0.3  # it makes progress along the reference


def test_mpc_with_a_cbf_and_two_footprint_circles(client: httpx.Client, model_id: str) -> None:
    circle = Circle((1.2, 0.0), 0.3)
    footprint = [{"offset": [0.15, 0], "radius": 0.15}, {"offset": [-0.15, 0], "radius": 0.15}]
    body = _mpc_body(model_id, obstacles=[obstacle_json(circle)], footprint=footprint,
                     cbf_gamma=0.5, reference=[[0, 0], [1.2, 0.0], [3, 0]])
    r = client.post("/v1/mpc", json=body)
    assert r.status_code == 200, r.text
    assert r.json()["status"] in ("optimal", "relaxed") and r.json()["min_clearance"] >= -1e-3


def test_mpc_bad_input_is_4xx_naming_the_field(client: httpx.Client, model_id: str) -> None:
    cases = [
        (_mpc_body(model_id, obstacles=[{"type": "circle", "center": [1, 0], "radius": 0}]),
         422, "obstacles[0].radius"),
        (_mpc_body(model_id, horizon=51), 422, "horizon"),
        (_mpc_body(model_id, horizon=0), 422, "horizon"),
        (_mpc_body(model_id, state={**STATE0, "phase": 1.5}), 422, "state.phase"),
        (_mpc_body(model_id, reference=[[0, 0, 1]]), 422, "reference[0]"),
        (_mpc_body(model_id, footprint=[]), 422, "footprint"),
        (_mpc_body(model_id, last_command=[0, 0]), 422, "last_command"),
        (_mpc_body(model_id, solver="nope"), 422, "solver"),
        (_mpc_body(model_id, cbf_gamma=1.0), 422, "cbf_gamma"),
        (_mpc_body(model_id, substeps=-1), 422, "substeps"),
        (_mpc_body(model_id, substeps=9), 422, "substeps"),
        (_mpc_body(model_id, substeps=1.5), 422, "substeps"),
        (_mpc_body(model_id, warm_start=[[0, 0, 0]]), 422, "warm_start"),
        (_mpc_body("mdl_000000000000"), 404, "model_id"),
        (_mpc_body("../etc"), 404, "model_id"),
    ]
    for body, code, field in cases:
        r = client.post("/v1/mpc", json=body)
        assert r.status_code == code, (body, r.text)
        assert _detail(r)["field"] == field, (body, _detail(r))


def test_mpc_without_a_margin_keeps_the_default_one(client: httpx.Client,
                                                    model_id: str) -> None:
    """A request that names no margin keeps DEFAULT_MARGIN from the obstacle (the measured
    one), where margin 0 (the paper's) rides the obstacle's edge."""
    circle = Circle((1.0, 0.05), 0.3)
    body = _mpc_body(model_id, obstacles=[obstacle_json(circle)],
                     footprint=[{"offset": [0, 0], "radius": 0.2}])
    default = client.post("/v1/mpc", json=body).json()
    paper = client.post("/v1/mpc", json={**body, "margin": 0.0}).json()
    assert default["status"] == paper["status"] == "optimal", (default, paper)
    assert default["min_clearance"] >= DEFAULT_MARGIN - 1e-3
    assert paper["min_clearance"] < DEFAULT_MARGIN / 2  # the constraint binds there


def test_mpc_without_a_heading_weight_uses_the_default_one(client: httpx.Client,
                                                          model_id: str) -> None:
    """Left out, ``weight_yaw`` is DEFAULT_WEIGHT_YAW; a larger heading weight can only lower
    the optimum's heading error (a property of the exact optimum of a weighted convex cost:
    the Koopman model's MPC without obstacles is one QP). The reference runs to the robot's
    left, so every reference heading is pi / 2 and the robot starts at 0."""
    body = _mpc_body(model_id, reference=[[0, 0], [0, 3]])

    def heading_error(**kw: Any) -> float:
        r = client.post("/v1/mpc", json={**body, **kw})
        assert r.status_code == 200 and r.json()["status"] == "optimal", r.text
        yaw = np.asarray(r.json()["predicted"])[:, 2]
        return float(np.sum((yaw - np.pi / 2) ** 2))

    default, weak = heading_error(), heading_error(weight_yaw=1.0)
    assert DEFAULT_WEIGHT_YAW > 1.0
    assert default == pytest.approx(heading_error(weight_yaw=DEFAULT_WEIGHT_YAW), abs=1e-9)
    assert default < weak - 1e-3, (default, weak)
    r = client.post("/v1/mpc", json={**body, "weight_yaw": -1})
    assert r.status_code == 422 and _detail(r)["field"] == "weight_yaw", r.text


def test_mpc_slows_near_a_wall_by_default(client: httpx.Client, model_id: str) -> None:
    """A wall along the path, its face half of DEFAULT_SLOW_DISTANCE beyond a 0.2 m circle and
    the default margin: left out, slow_distance / slow_floor are the defaults and the forward
    command tops out at max(floor, 0.5) of the box; 0 switches it off (the full box)."""
    face = 0.2 + DEFAULT_MARGIN + 0.5 * DEFAULT_SLOW_DISTANCE
    wall = Box((5.0, face + 0.05), (30.0, 0.1))
    body = _mpc_body(model_id, obstacles=[obstacle_json(wall)], reference=[[0, 0], [20, 0]],
                     footprint=[{"offset": [0, 0], "radius": 0.2}], speed=2.0, horizon=6)

    def top_vx(**kw: Any) -> float:
        r = client.post("/v1/mpc", json={**body, **kw})
        assert r.status_code == 200 and r.json()["status"] == "optimal", r.text
        return float(np.max(np.asarray(r.json()["commands"])[:, 0]))

    scale = max(DEFAULT_SLOW_FLOOR[0], 0.5)
    assert top_vx() == pytest.approx(scale * 0.8, abs=1e-3)
    assert top_vx(slow_distance=0) == pytest.approx(0.8, abs=1e-3)
    assert top_vx(slow_floor=[0.3, 0.3, 0.3]) == pytest.approx(0.5 * 0.8, abs=1e-3)
    for bad in ({"slow_floor": [0, 1, 1]}, {"slow_floor": [1, 1.5, 1]},
                {"slow_floor": [0.5, 0.5]}, {"slow_distance": -0.1}):
        r = client.post("/v1/mpc", json={**body, **bad})
        # the field, and the entry where there is one ("slow_floor[1]")
        assert r.status_code == 422 and _detail(r)["field"].startswith(next(iter(bad))), r.text


def test_mpc_substeps_constrain_the_chord_between_steps(client: httpx.Client,
                                                       model_id: str) -> None:
    """A 4 cm wall 0.45 m ahead at 0.6 m/s: what each answer reports as its violation is what
    its constraint points miss: the steps only with ``substeps`` 0, the steps and 3 points on
    each segment (from the current pose) with 3."""
    wall = Box((0.45, 0.0), (0.04, 0.3))
    state = {**STATE0, "vx": 0.6}
    for S in (0, 3):
        body = _mpc_body(model_id, obstacles=[obstacle_json(wall)], state=state,
                         footprint=[{"offset": [0, 0], "radius": 0.05}], horizon=6,
                         speed=0.8, last_command=[0.6, 0, 0], substeps=S, margin=0.0)
        r = client.post("/v1/mpc", json=body)
        assert r.status_code == 200, r.text
        out = r.json()
        path = np.vstack([[0.0, 0.0], np.asarray(out["predicted"])[:, :2]])
        s = np.arange(S + 1) / (S + 1)
        pts = np.vstack([(1 - s)[:, None] * a + s[:, None] * b
                         for a, b in itertools.pairwise(path)] + [path[-1:]])[1:]
        sd = signed_distance(wall, pts)
        assert out["violation"] == pytest.approx(max(0.0, 0.05 - float(sd.min())), abs=1e-4)
        assert out["min_clearance"] == pytest.approx(float(sd.min()) - 0.05, abs=1e-4)


def test_mpc_boxed_in_is_200_relaxed_or_stop(client: httpx.Client, model_id: str) -> None:
    # four walls 0.1 m from the robot's centre, inside its 0.2 m footprint: nowhere to go
    walls = [Box((0.15, 0.0), (0.1, 1.0)), Box((-0.15, 0.0), (0.1, 1.0)),
             Box((0.0, 0.15), (1.0, 0.1)), Box((0.0, -0.15), (1.0, 0.1))]
    r = client.post("/v1/mpc", json=_mpc_body(model_id, obstacles=[obstacle_json(w)
                                                                   for w in walls]))
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["status"] in ("relaxed", "infeasible"), out
    if out["status"] == "infeasible":
        assert np.allclose(out["commands"], 0.0)
    else:
        assert out["violation"] > 0


# ---------------------------------------------------------------- sessions


def _session_body(model_id: str, **kw: Any) -> dict[str, Any]:
    body = {"model_id": model_id, "bounds": [0, 0, 4, 3], "goal": [3.5, 1.5],
            "obstacles": [obstacle_json(Circle((2.0, 1.5), 0.4))],
            "footprint": [{"offset": [0, 0], "radius": 0.2}], "horizon": 6, "speed": 0.4,
            "solver": "osqp", "cbf_gamma": None, "start": [0.5, 1.5]}
    return {**body, **kw}


def _as_predicted(out: dict[str, Any], state: dict[str, Any]) -> dict[str, Any]:
    """The next state when the robot does what the model predicted for the first command."""
    (x, y, yaw), (vx, vy, wz) = out["predicted"][0], out["commands"][0]
    return {"px": x, "py": y, "yaw": yaw, "vx": vx, "vy": vy, "wz": wz,
            "phase": (state["phase"] + 0.5 / 0.8) % 1.0}


def test_session_flow(client: httpx.Client, model_id: str) -> None:
    r = client.post("/v1/sessions", json=_session_body(model_id))
    assert r.status_code == 201, r.text
    sid, wps = r.json()["id"], r.json()["waypoints"]
    assert len(wps) >= 3 and wps[0] == [0.5, 1.5] and wps[-1] == [3.5, 1.5]
    state = {**STATE0, "px": 0.5, "py": 1.5}
    dists = []
    for _ in range(40):  # bounded
        r = client.post(f"/v1/sessions/{sid}/step", json={"state": state})
        assert r.status_code == 200, r.text
        out = r.json()
        assert out["status"] in ("optimal", "relaxed", "infeasible")
        assert len(out["commands"]) == 6 and out["waypoints"] == wps
        dists.append(out["distance_to_goal"])
        if out["goal_reached"]:
            break
        state = _as_predicted(out, state)
    assert out["goal_reached"] or dists[-1] < dists[0] - 2.0, dists
    info = client.get(f"/v1/sessions/{sid}").json()
    assert info["steps"] == len(dists) and info["model_id"] == model_id
    assert info["last_command"] == out["commands"][0]
    assert client.delete(f"/v1/sessions/{sid}").status_code == 204
    assert client.get(f"/v1/sessions/{sid}").status_code == 404
    r = client.post(f"/v1/sessions/{sid}/step", json={"state": state})
    assert r.status_code == 404 and _detail(r)["field"] == "id"
    assert client.delete(f"/v1/sessions/{sid}").status_code == 404


def test_session_plans_from_the_first_state(client: httpx.Client, model_id: str) -> None:
    body = _session_body(model_id)
    del body["start"]
    r = client.post("/v1/sessions", json=body)
    assert r.status_code == 201 and r.json()["waypoints"] is None
    sid = r.json()["id"]
    try:
        r = client.post(f"/v1/sessions/{sid}/step",
                        json={"state": {**STATE0, "px": 2.0, "py": 1.5}})  # inside the circle
        assert r.status_code == 422 and _detail(r)["field"] == "state"
        r = client.post(f"/v1/sessions/{sid}/step",
                        json={"state": {**STATE0, "px": 0.6, "py": 1.4}})
        assert r.status_code == 200, r.text
        assert r.json()["waypoints"][0] == [0.6, 1.4]
    finally:
        client.delete(f"/v1/sessions/{sid}")


def test_session_bad_requests(client: httpx.Client, model_id: str) -> None:
    cases = [
        (_session_body("mdl_000000000000"), 404, "model_id"),
        (_session_body(model_id, horizon=500), 422, "horizon"),
        (_session_body(model_id, solver="nope"), 422, "solver"),
        (_session_body(model_id, start=[2.0, 1.5]), 422, "start"),
        (_session_body(model_id, goal=[9.0, 1.5]), 422, "goal"),
        (_session_body(model_id, bounds=[0, 0, -1, 3]), 422, "bounds"),
        (_session_body(model_id, obstacles=[{"type": "box", "center": [1, 1], "size": [1]}]),
         422, "obstacles[0].size"),
    ]
    for body, code, field in cases:
        r = client.post("/v1/sessions", json=body)
        assert r.status_code == code, (body, r.text)
        assert _detail(r)["field"] == field, (body, _detail(r))
    r = client.post("/v1/sessions/ses_000000000000/step", json={"state": {"px": 0}})
    assert r.status_code == 422  # the body is checked before the id is looked up


def test_session_cap_is_429(client: httpx.Client, model_id: str) -> None:
    ids = []
    try:
        for _ in range(MAX_SESSIONS):
            r = client.post("/v1/sessions", json=_session_body(model_id))
            assert r.status_code == 201, r.text
            ids.append(r.json()["id"])
        r = client.post("/v1/sessions", json=_session_body(model_id))
        assert r.status_code == 429 and _detail(r)["code"] == "limit_exceeded"
        assert int(r.headers["retry-after"]) >= 1
    finally:
        for sid in ids:
            assert client.delete(f"/v1/sessions/{sid}").status_code == 204
    r = client.post("/v1/sessions", json=_session_body(model_id))  # room again
    assert r.status_code == 201
    assert client.delete(f"/v1/sessions/{r.json()['id']}").status_code == 204


def test_session_follows_a_given_path(client: httpx.Client, model_id: str) -> None:
    """``path`` instead of ``bounds``/``goal``/``start``: no planning, the waypoints as given,
    ``path_remaining`` counts down, and the closed loop is not 'reached' at its start."""
    loop = [[0, 0], [1.5, 0], [1.5, 1.5], [0, 1.5], [0, 0]]
    body = {"model_id": model_id, "path": loop, "horizon": 4, "speed": 0.4, "solver": "osqp"}
    r = client.post("/v1/sessions", json=body)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    try:
        assert r.json()["waypoints"] == loop
        info = client.get(f"/v1/sessions/{sid}").json()
        assert info["given_path"] is True and info["goal"] == [0, 0]
        state, remaining = dict(STATE0), []
        for _ in range(60):  # bounded: 6 m at 0.4 m/s is ~30 steps
            out = client.post(f"/v1/sessions/{sid}/step", json={"state": state}).json()
            remaining.append(out["path_remaining"])
            if out["goal_reached"]:
                break
            state = _as_predicted(out, state)
        assert remaining[0] == pytest.approx(6.0, abs=0.01)
        assert out["goal_reached"] and len(remaining) >= 12, remaining
    finally:
        client.delete(f"/v1/sessions/{sid}")


def test_session_path_bad_requests(client: httpx.Client, model_id: str) -> None:
    loop = [[0, 0], [1, 0], [1, 1]]
    base = {"model_id": model_id}
    cases = [
        ({**base, "path": loop, "goal": [1, 1]}, "goal"),
        ({**base, "path": loop, "start": [0, 0]}, "start"),
        ({**base, "path": [[0, 0]]}, "path"),
        ({**base, "path": [[1, 1], [1, 1]]}, "path"),
        ({**base, "path": [[0, 0], [1, "x"]]}, "path[1][1]"),
        ({**base, "goal": [1, 1]}, "bounds"),
        ({**base, "bounds": [0, 0, 4, 3]}, "goal"),
    ]
    for body, field in cases:
        r = client.post("/v1/sessions", json=body)
        assert r.status_code == 422, (body, r.text)
        assert _detail(r)["field"] == field, (body, _detail(r))
