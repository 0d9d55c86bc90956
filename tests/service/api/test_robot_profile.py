"""Robot profiles through a real uvicorn server: a log upload and a fit carry one, the model
stores it, and /v1/mpc and /v1/sessions use it when the request gives no footprint or bounds."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from service.robot import G1
from tests.helpers import npz_bytes, running_server, synthetic_trajectory, wait_job

#: a made-up robot: one wide circle and a slow forward speed, far from g1's
WIDE = {"name": "wide_bot", "footprint": [{"offset": [0.0, 0.0], "radius": 0.45}],
        "u_min": [-0.1, -0.1, -0.5], "u_max": [0.1, 0.1, 0.5]}
STATE0 = {"px": 0.0, "py": 0.0, "yaw": 0.0, "vx": 0.0, "vy": 0.0, "wz": 0.0, "phase": 0.0}
#: a wall 0.7 m to the left of the straight run from (0, 0) to (3, 0)
WALL = {"type": "box", "center": [1.5, 0.7], "size": [3.0, 0.1]}


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[httpx.Client]:
    with (running_server(tmp_path_factory.mktemp("store")) as base,
          httpx.Client(base_url=base, timeout=60) as c):
        yield c


def _upload(client: httpx.Client, seed: int, robot: dict[str, Any] | None) -> httpx.Response:
    data = {} if robot is None else {"robot": json.dumps(robot)}
    return client.post("/v1/logs", files={"file": (f"l{seed}.npz", npz_bytes(
        synthetic_trajectory(seed, duration=20.0)))}, data=data)


def _fit(client: httpx.Client, logs: list[str], robot: dict[str, Any] | None = None) -> str:
    body: dict[str, Any] = {"logs": logs, "model": {"kind": "integrator"}}
    if robot is not None:
        body["robot"] = robot
    r = client.post("/v1/fits", json=body)
    assert r.status_code == 202, r.text
    job = wait_job(client, r.json()["job_id"])
    assert job["status"] == "succeeded", job["error"]
    return str(job["model_id"])


@pytest.fixture(scope="module")
def models(client: httpx.Client) -> dict[str, str]:
    """A model of logs uploaded without a profile (g1), one of logs uploaded with WIDE (the
    fit inherits it), and one whose fit names WIDE over g1 logs."""
    plain = [_upload(client, s, None).json()["id"] for s in (1, 2)]
    wide = []
    for s in (3, 4):
        r = _upload(client, s, WIDE)
        assert r.status_code == 201, r.text
        assert r.json()["robot"]["name"] == "wide_bot"
        wide.append(r.json()["id"])
    return {"g1": _fit(client, plain), "wide_logs": _fit(client, wide),
            "wide_fit": _fit(client, plain, WIDE)}


def test_profiles_round_trip(client: httpx.Client, models: dict[str, str]) -> None:
    g1 = client.get(f"/v1/models/{models['g1']}").json()["robot"]
    assert g1 == G1.to_dict()
    for key in ("wide_logs", "wide_fit"):
        robot = client.get(f"/v1/models/{models[key]}").json()["robot"]
        assert robot["name"] == "wide_bot" and robot["footprint"][0]["radius"] == 0.45
        assert robot["u_max"] == [0.1, 0.1, 0.5]
    listed = {m["id"]: m["robot"]["name"] for m in client.get("/v1/models").json()["items"]}
    assert listed[models["g1"]] == "g1" and listed[models["wide_fit"]] == "wide_bot"
    logs = client.get("/v1/logs").json()["items"]
    assert {m["robot"]["name"] for m in logs} == {"g1", "wide_bot"}


def _mpc(client: httpx.Client, model_id: str, **kw: Any) -> dict[str, Any]:
    body = {"model_id": model_id, "state": STATE0, "reference": [[0, 0], [3, 0]],
            "obstacles": [WALL], "horizon": 4, "speed": 0.8, "solver": "osqp", **kw}
    r = client.post("/v1/mpc", json=body)
    assert r.status_code == 200, r.text
    out: dict[str, Any] = r.json()
    return out


def test_mpc_uses_the_models_profile_when_the_request_gives_none(
        client: httpx.Client, models: dict[str, str]) -> None:
    # min_clearance = sd - radius of the footprint used: the wall is 0.65 m from the robot
    wide = _mpc(client, models["wide_fit"])
    assert wide["min_clearance"] == pytest.approx(0.65 - 0.45, abs=0.03)
    assert max(abs(c[0]) for c in wide["commands"]) <= 0.1 + 1e-6  # the profile's u_max
    g1 = _mpc(client, models["g1"])
    g1_r = max(c.radius for c in G1.footprint)
    assert g1["min_clearance"] == pytest.approx(0.65 - g1_r, abs=0.03)
    assert max(c[0] for c in g1["commands"]) > 0.1  # g1 may walk at up to 0.8 m/s
    # what the request gives wins over the profile
    given = _mpc(client, models["wide_fit"], footprint=[{"offset": [0, 0], "radius": 0.2}],
                 u_min=[-0.8, -0.3, -0.8], u_max=[0.8, 0.3, 0.8])
    assert given["min_clearance"] == pytest.approx(0.65 - 0.2, abs=0.03)
    assert max(c[0] for c in given["commands"]) > 0.1


def test_session_uses_the_models_profile(client: httpx.Client, models: dict[str, str]) -> None:
    body = {"model_id": models["wide_fit"], "bounds": [-1, -1, 4, 1.5], "obstacles": [WALL],
            "goal": [3.0, 0.0], "start": [0.0, 0.0], "horizon": 4, "speed": 0.8,
            "solver": "osqp"}
    r = client.post("/v1/sessions", json=body)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    try:
        # the A* clearance defaults to the profile footprint's half width (0.45 m): the
        # path keeps at least that far below the wall's lower face (y = 0.65)
        assert max(p[1] for p in r.json()["waypoints"]) <= 0.65 - 0.45 + 0.05
        step = client.post(f"/v1/sessions/{sid}/step", json={"state": STATE0}).json()
        assert step["min_clearance"] == pytest.approx(0.65 - 0.45, abs=0.05)
        assert max(abs(c[0]) for c in step["commands"]) <= 0.1 + 1e-6
    finally:
        client.delete(f"/v1/sessions/{sid}")


@pytest.mark.parametrize(("robot", "field"), [
    ({"name": "bot"}, "robot.footprint"),
    ({"name": "g1", "u_min": [0.1, -0.3, -0.8]}, "robot.u_min[0]"),
    ({"name": "g1", "u_max": [0.8, -0.1, 0.8]}, "robot.u_max[1]"),
    ({"name": "g1", "footprint": [{"offset": [0, 0], "radius": -1}]}, "robot.footprint[0].radius"),
    ({"name": "bad name!"}, "robot.name"),
    ({"name": "g1", "colour": "red"}, "robot.colour"),
])
def test_bad_profile_is_422_naming_the_field(client: httpx.Client, models: dict[str, str],
                                             robot: dict[str, Any], field: str) -> None:
    r = client.post("/v1/fits", json={"logs": [], "model": {"kind": "integrator"},
                                      "robot": robot})
    assert r.status_code == 422, r.text
    assert r.json()["detail"]["field"] == field, r.json()


def test_bad_profile_on_a_log_upload_is_422(client: httpx.Client) -> None:
    r = _upload(client, 9, {"name": "g1", "u_max": [0.8, 0.3]})
    assert r.status_code == 422, r.text
    assert r.json()["detail"]["field"] == "robot.u_max"
    r = _upload(client, 9, "not json")  # type: ignore[arg-type]
    assert r.status_code == 422


def test_logs_of_two_robots_cannot_be_fitted_together(client: httpx.Client,
                                                        models: dict[str, str]) -> None:
    logs = client.get("/v1/logs").json()["items"]
    by = {m["robot"]["name"]: m["id"] for m in logs}
    r = client.post("/v1/fits", json={"logs": [by["g1"], by["wide_bot"]],
                                      "model": {"kind": "integrator"}})
    assert r.status_code == 422, r.text
    assert r.json()["detail"]["field"] == "logs[1]"
