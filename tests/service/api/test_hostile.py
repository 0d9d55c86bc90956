"""Issue 14, memory/CPU and contract classes: tiny hostile requests against a real server.

The server runs under an address-space cap (``prlimit --as``, ``BOMB_AS_LIMIT``): a bomb that
got through would make it fail (MemoryError -> 500, or death) instead of eating the machine.
Every test ends by checking that the server still answers.
"""

from __future__ import annotations

import io
import json
import time
import zipfile
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest

from service.errors import LogFormatError
from tests.helpers import (
    BOMB_AS_LIMIT,
    csv_bytes,
    fit_over_http,
    npz_bytes,
    running_server,
    synthetic_trajectory,
    wait_job,
)

STATE = {"px": 0.0, "py": 0.0, "yaw": 0.0, "vx": 0.1, "vy": 0.0, "wz": 0.0, "phase": 0.5}


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[httpx.Client]:
    prefix = ("prlimit", f"--as={BOMB_AS_LIMIT}", "--")
    env = {"KOOPNAV_MPC_TIME_BUDGET_S": "0.3"}
    with running_server(tmp_path_factory.mktemp("store"), env, prefix) as base, \
            httpx.Client(base_url=base, timeout=60) as c:
        yield c


@pytest.fixture(scope="module")
def model_id(client: httpx.Client) -> str:
    return fit_over_http(client, {"kind": "koopman", "poly_degree": 2, "phase": True})


def _alive(client: httpx.Client) -> None:
    assert client.get("/healthz").status_code == 200


def _error(r: httpx.Response, status: int, field: str | None) -> dict[str, Any]:
    assert r.status_code == status, r.text
    detail: dict[str, Any] = r.json()["detail"]
    if field is not None:
        assert detail["field"] == field, detail
    return detail


# ---------------------------------------------------------------- NPZ guards


def _npy_header(n: int) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": "<f8", "fortran_order": False, "shape": (n,)})
    return buf.getvalue()


def _bomb(member: str, payload_bytes: int) -> bytes:
    """An NPZ of the 10 columns where ``t`` is a deflated run of zeros of ``payload_bytes``
    (about 1000:1), stored as ``member`` (``t`` without the ``.npy`` suffix skipped the guard)."""
    cols = synthetic_trajectory(3, duration=2.0).to_arrays()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, arr in cols.items():
            if name == "t":
                continue
            z.writestr(f"{name}.npy", npz_member(arr))
        with z.open(member, "w", force_zip64=True) as f:
            f.write(_npy_header(payload_bytes // 8))
            chunk = bytes(1 << 20)
            for _ in range(payload_bytes >> 20):
                f.write(chunk)
    return buf.getvalue()


def npz_member(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


@pytest.mark.parametrize("member", ["t", "t.npy"])
def test_npz_decompression_bomb_is_refused(client: httpx.Client, member: str) -> None:
    data = _bomb(member, 1 << 30)  # 1 GiB of zeros in ~1 MB
    assert len(data) < 2_000_000
    r = client.post("/v1/logs", files={"file": ("bomb.npz", data)})
    _error(r, 422, "file")
    assert client.get("/v1/logs").json()["items"] == []
    _alive(client)


def test_npz_header_claiming_a_huge_array_is_refused(client: httpx.Client) -> None:
    """A member whose .npy header claims 1e12 samples but holds 8 bytes: numpy.load would
    allocate what the header claims."""
    cols = synthetic_trajectory(4, duration=2.0).to_arrays()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, arr in cols.items():
            data = _npy_header(10**12) + bytes(8) if name == "vx" else npz_member(arr)
            z.writestr(name, data)
    _error(client.post("/v1/logs", files={"file": ("h.npz", buf.getvalue())}), 422, "file")
    _alive(client)


# ---------------------------------------------------------------- cost before allocation


def _polygon(n: int, r: float = 400.0) -> dict[str, Any]:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return {"type": "polygon", "vertices": [[float(r * np.cos(t)), float(r * np.sin(t))]
                                            for t in a]}


def test_plan_cost_is_bounded_before_allocation(client: httpx.Client) -> None:
    """A 40 kB body (a 1000-vertex polygon over a 1e6-cell grid) made numpy allocate 14 GiB."""
    body = {"bounds": [-500, -500, 500, 500], "start": [-499, -499], "goal": [499, 499],
            "obstacles": [_polygon(1000)], "resolution": 1.0, "clearance": 0.1}
    t0 = time.monotonic()
    detail = _error(client.post("/v1/plan", json=body), 422, "obstacles[0]")
    assert "KOOPNAV_MAX_PLAN_WORK" in detail["message"]
    assert time.monotonic() - t0 < 10  # refused from arithmetic, not after the work
    # the same cost through a session's planning
    session = {"model_id": "mdl_000000000000", **body}
    session.pop("resolution")
    session["resolution"] = 1.0
    r = client.post("/v1/sessions", json=session)
    assert r.status_code in (404, 422), r.text  # the unknown model or the cost: never a 5xx
    _alive(client)


def test_session_planning_cost_is_bounded(client: httpx.Client, model_id: str) -> None:
    body = {"model_id": model_id, "bounds": [-500, -500, 500, 500], "start": [-499, -499],
            "goal": [499, 499], "obstacles": [_polygon(1000)], "resolution": 1.0,
            "clearance": 0.1}
    _error(client.post("/v1/sessions", json=body), 422, "obstacles[0]")
    _alive(client)


def test_total_obstacle_vertices_are_capped(client: httpx.Client) -> None:
    body = {"bounds": [-500, -500, 500, 500], "start": [-499, -499], "goal": [499, 499],
            "obstacles": [_polygon(1000, r=1 + i) for i in range(11)], "resolution": 10.0}
    detail = _error(client.post("/v1/plan", json=body), 422, "obstacles")
    assert "KOOPNAV_MAX_OBSTACLE_VERTICES" in detail["message"]


def test_mpc_rows_are_capped(client: httpx.Client, model_id: str) -> None:
    circles = [{"type": "circle", "center": [float(x), 0.0], "radius": 0.05}
               for x in np.linspace(1, 5, 100)]
    body = {"model_id": model_id, "state": STATE, "reference": [[0, 0], [3, 0]],
            "obstacles": circles, "horizon": 50,
            "footprint": [{"offset": [0, 0], "radius": 0.2}] * 8}
    detail = _error(client.post("/v1/mpc", json=body), 422, "obstacles")
    assert "KOOPNAV_MAX_MPC_ROWS" in detail["message"]


@pytest.mark.parametrize("solver", ["daqp", "osqp", "piqp", "clarabel"])
def test_every_backend_honours_the_time_budget(
    client: httpx.Client, model_id: str, solver: str
) -> None:
    """At the row cap, obstacles all around the robot: DAQP ran > 180 s on such a request.
    The budget is 0.3 s here; the bound below is generous for a shared 2-core machine."""
    rng = np.random.default_rng(0)
    circles = [{"type": "circle", "center": [float(x), float(y)], "radius": 0.05}
               for x, y in rng.uniform(-0.6, 0.6, (5, 2))]
    body = {"model_id": model_id, "state": STATE, "reference": [[0, 0], [3, 0]],
            "obstacles": circles, "horizon": 50, "solver": solver,
            "footprint": [{"offset": [0.05 * i, 0], "radius": 0.2} for i in range(8)]}
    t0 = time.monotonic()
    r = client.post("/v1/mpc", json=body)
    elapsed = time.monotonic() - t0
    assert r.status_code == 200, r.text
    assert r.json()["status"] in ("relaxed", "infeasible")  # respected, never "optimal"
    assert elapsed < 8.0, f"{solver} took {elapsed:.1f} s against a 0.3 s budget"
    _alive(client)


def test_mlp_work_is_bounded_before_queueing(client: httpx.Client) -> None:
    log = client.post("/v1/logs", files={"file": ("m.npz", npz_bytes(
        synthetic_trajectory(8, duration=5.0)))}).json()["id"]
    for model, field in (({"kind": "mlp", "epochs": 100_000}, "model.epochs"),
                         ({"kind": "mlp", "batch_size": 1, "epochs": 400}, "model.batch_size"),
                         ({"kind": "mlp", "hidden": [4096] * 8}, "model.epochs")):
        detail = _error(client.post("/v1/fits", json={"logs": [log], "model": model}), 422, field)
        assert "KOOPNAV_MAX_MLP" in detail["message"]
    detail = _error(client.post("/v1/sweeps", json={"logs": [log], "model": {"epochs": 100_000}}),
                    422, "model.epochs")
    assert client.delete(f"/v1/logs/{log}").status_code == 204  # nothing was queued on it


# ---------------------------------------------------------------- bodies


def test_large_json_body_is_413_and_never_parsed(client: httpx.Client) -> None:
    big = json.dumps({"bounds": [0, 0, 1, 1], "start": [0.5, 0.5], "goal": [0.6, 0.6],
                      "obstacles": [{"type": "circle", "center": [9.0, 9.0], "radius": 0.1}]
                      * 200_000})
    assert len(big) > 8_000_000
    t0 = time.monotonic()
    r = client.post("/v1/plan", content=big, headers={"content-type": "application/json"})
    _error(r, 413, "body")
    assert "KOOPNAV_MAX_JSON_BYTES" in r.json()["detail"]["message"]
    assert time.monotonic() - t0 < 5
    _alive(client)


@pytest.mark.parametrize("path", ["/v1/fits", "/v1/sweeps", "/v1/plan", "/v1/mpc",
                                  "/v1/sessions", "/v1/models/mdl_000000000000/predict"])
def test_deeply_nested_json_is_422_naming_the_body(client: httpx.Client, path: str) -> None:
    body = "[" * 100_000 + "]" * 100_000
    r = client.post(path, content=body, headers={"content-type": "application/json"})
    _error(r, 422, "body")


def test_deeply_nested_spec_field_is_422(client: httpx.Client) -> None:
    r = client.post("/v1/fits", files={"file": ("x.csv", b"t\n")},
                    data={"spec": "[" * 100_000 + "]" * 100_000})
    _error(r, 422, "spec")


def test_csv_bad_last_row_is_named_without_python_parsing_every_row(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """2e6 rows with a bad last one: the whole file went through the Python slow path (13 s).
    Now only the bisected block around the bad row does."""
    import service.logs as logs

    n = 2_000_000
    lines = ["t,px,py,yaw,vx,vy,wz,cmd_vx,cmd_vy,cmd_wz"]
    lines += [f"{0.02 * i:.2f},0,0,0,0.1,0,0,0.1,0,0" for i in range(n)]
    lines[-1] += ",oops"
    data = ("\n".join(lines) + "\n").encode()
    seen: list[int] = []
    real = logs._csv_slow

    def counting(body: list[str], header: list[str], first_row: int = 1) -> Any:
        seen.append(len(body))
        return real(body, header, first_row)

    monkeypatch.setattr(logs, "_csv_slow", counting)
    with pytest.raises(LogFormatError) as info:
        logs.parse_log(data, "big.csv", max_samples=n)
    assert info.value.field == f"row {n}"
    assert sum(seen) <= logs.CSV_SLOW_ROWS


# ---------------------------------------------------------------- data that fails validation


def test_log_failing_validation_is_not_stored_and_listing_survives(client: httpx.Client) -> None:
    """Timestamps stepping by 5e-324 s: 500 *and* stored, then GET /v1/logs was 500 for all."""
    cols = synthetic_trajectory(9, duration=1.0).to_arrays()
    cols["t"] = np.arange(len(cols["t"]), dtype=np.float64) * np.float64(5e-324)
    before = client.get("/v1/logs").json()["items"]
    r = client.post("/v1/logs", files={"file": ("tiny-dt.csv", csv_bytes(cols))})
    _error(r, 422, "t")
    r = client.get("/v1/logs")
    assert r.status_code == 200 and r.json()["items"] == before


# ---------------------------------------------------------------- hostile numbers


@pytest.mark.parametrize(("body", "field"), [
    ({"bounds": [-1e308, -1e308, 1e308, 1e308]}, "bounds[0]"),
    ({"resolution": 5e-324}, "resolution"),
    ({"obstacles": [{"type": "box", "center": [5, 5], "size": [1e308, 1e308]}]},
     "obstacles[0].size[0]"),
    ({"clearance": 1e308}, "clearance"),
    ({"start": [True, 1]}, "start[0]"),
])
def test_plan_hostile_numbers_are_422(client: httpx.Client, body: dict[str, Any],
                                      field: str) -> None:
    base = {"bounds": [0, 0, 10, 10], "start": [1, 1], "goal": [9, 9]}
    _error(client.post("/v1/plan", json={**base, **body}), 422, field)


def test_resolution_too_fine_for_the_bounds_is_422_not_500(client: httpx.Client) -> None:
    body = {"bounds": [-1e6, -1e6, 1e6, 1e6], "start": [0, 0], "goal": [1, 1],
            "resolution": 1e-300}
    _error(client.post("/v1/plan", json=body), 422, "resolution")


def test_huge_obstacle_around_the_robot_is_respected_or_refused(
    client: httpx.Client, model_id: str
) -> None:
    """A 1e308 box around the robot was ignored (nan distances) and the MPC said "optimal"."""
    base = {"model_id": model_id, "state": STATE, "reference": [[0, 0], [1, 0]]}
    big = {"type": "box", "center": [0, 0], "size": [1e308, 1e308]}
    _error(client.post("/v1/mpc", json={**base, "obstacles": [big]}), 422,
           "obstacles[0].size[0]")
    largest = {"type": "box", "center": [0, 0], "size": [1e6, 1e6]}
    r = client.post("/v1/mpc", json={**base, "obstacles": [largest]})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["status"] != "optimal" and out["violation"] > 0, out


def test_step_with_huge_state_is_422_and_distance_always_a_number(
    client: httpx.Client, model_id: str
) -> None:
    r = client.post("/v1/sessions", json={"model_id": model_id, "path": [[0, 0], [2, 0]]})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    for state, field in (({**STATE, "px": 1e308}, "state.px"), ({**STATE, "vx": 1e300},
                                                               "state.vx")):
        _error(client.post(f"/v1/sessions/{sid}/step", json={"state": state}), 422, field)
    r = client.post(f"/v1/sessions/{sid}/step",
                    json={"state": {**STATE, "px": 1e6, "py": -1e6, "vx": 100.0}})
    assert r.status_code in (200, 503), r.text
    if r.status_code == 200:
        assert isinstance(r.json()["distance_to_goal"], float)


@pytest.mark.parametrize(("extra", "field"), [
    ({"seed": -1}, "seed"), ({"seed": 2**40}, "seed"), ({"dt": True}, "dt"),
    ({"window": 3.0}, "window"), ({"model": {"epochs": True}}, "model.epochs"),
    ({"model": {"poly_degree": "2"}}, "model.poly_degree"),
])
def test_fit_numbers_are_strict(client: httpx.Client, extra: dict[str, Any], field: str) -> None:
    _error(client.post("/v1/fits", json={"logs": ["log_000000000000"], **extra}), 422, field)


def test_booleans_are_not_numbers_anywhere(client: httpx.Client, model_id: str) -> None:
    r = client.post(f"/v1/models/{model_id}/predict",
                    json={"state": {**STATE, "px": True}, "commands": [[0, 0, 0]]})
    _error(r, 422, "state.px")


def test_a_fit_with_valid_numbers_still_runs(client: httpx.Client) -> None:
    files = [("file", ("a.npz", npz_bytes(synthetic_trajectory(31, duration=10.0))))]
    spec = {"model": {"kind": "linear"}, "seed": 4_294_967_295, "window": 4,
            "validation_fraction": 0}
    r = client.post("/v1/fits", files=files, data={"spec": json.dumps(spec)})
    assert r.status_code == 202, r.text
    job = wait_job(client, r.json()["job_id"])
    assert job["status"] == "succeeded", job["error"]
