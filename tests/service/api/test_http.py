"""The curl flow against a real uvicorn server (a subprocess on 127.0.0.1), end to end.

upload CSV + NPZ -> bad logs 422 -> fit -> poll -> model with A/B/eigenvalues -> download ->
predict -> delete; the one-request multipart upload+fit; 404s for unknown and path-like ids.
"""

from __future__ import annotations

import io
import json
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from tests.helpers import (
    csv_bytes,
    npz_bytes,
    spawn_server,
    stop_server,
    synthetic_trajectory,
    wait_job,
)


def _upload(client: httpx.Client, name: str, data: bytes) -> dict[str, Any]:
    r = client.post("/v1/logs", files={"file": (name, data)})
    assert r.status_code == 201, r.text
    return r.json()


def test_health(client: httpx.Client) -> None:
    r = client.get("/healthz")
    assert r.status_code == 200
    assert r.json()["status"] == "ok" and r.json()["version"]
    # dev installs every backend and CasADi; the default one is what a bare install has
    assert {"daqp", "osqp", "ipopt"} <= set(r.json()["solvers"])


def test_health_reports_the_solver_processes(tmp_path: Path) -> None:
    """The default server's one solver process shows up as ready (it starts beside the
    server); with KOOPNAV_SESSION_WORKERS=0 there is none to report."""
    proc, base = spawn_server(tmp_path / "a")
    try:
        deadline = time.monotonic() + 60
        while (got := httpx.get(f"{base}/healthz").json()["solver_processes"]) != {
                "configured": 1, "ready": 1}:
            assert got is not None and got["configured"] == 1, got
            assert time.monotonic() < deadline, f"solver process not ready: {got}"
            time.sleep(0.1)
    finally:
        stop_server(proc)
    proc, base = spawn_server(tmp_path / "b", env={"KOOPNAV_SESSION_WORKERS": "0"})
    try:
        assert httpx.get(f"{base}/healthz").json()["solver_processes"] is None
    finally:
        stop_server(proc)


def test_curl_flow(client: httpx.Client) -> None:
    logs = [
        _upload(client, "a.csv", csv_bytes(synthetic_trajectory(10))),
        _upload(client, "b.npz", npz_bytes(synthetic_trajectory(11))),
        _upload(client, "c.csv", csv_bytes(synthetic_trajectory(12))),
    ]
    for meta in logs:
        assert meta["samples"] == 3001 and meta["has_phase"] is True
        assert meta["rate_hz"] == pytest.approx(50.0) and meta["duration_s"] == pytest.approx(60)
        assert client.get(f"/v1/logs/{meta['id']}").json()["id"] == meta["id"]
    listed = [m["id"] for m in client.get("/v1/logs").json()["items"]]
    assert all(m["id"] in listed for m in logs)

    # a bad log: 422 naming the column
    cols = synthetic_trajectory(13, duration=2.0).to_arrays()
    del cols["wz"]
    r = client.post("/v1/logs", files={"file": ("bad.csv", csv_bytes(cols))})
    assert r.status_code == 422
    assert r.json()["detail"]["field"] == "wz" and "'wz'" in r.json()["detail"]["message"]

    r = client.post(
        "/v1/fits",
        json={"logs": [m["id"] for m in logs], "model": {"kind": "koopman"}, "seed": 1},
    )
    assert r.status_code == 202, r.text
    assert r.json()["log_ids"] == [m["id"] for m in logs]
    job = wait_job(client, r.json()["job_id"])
    assert job["status"] == "succeeded", job["error"]
    assert job["progress"] == 1.0
    model_id = job["model_id"]

    model = client.get(f"/v1/models/{model_id}").json()
    assert model["kind"] == "koopman" and model["lift_dim"] == 72 and model["dt"] == 0.5
    a, b = np.asarray(model["A"]), np.asarray(model["B"])
    assert a.ndim == 2 and a.shape[0] == a.shape[1] >= model["state_dim"]
    assert b.shape == (a.shape[0], 3)
    after = np.asarray(model["eigenvalues"]["after"])
    assert after.shape[1] == 2 and np.all(np.hypot(after[:, 0], after[:, 1]) <= 1 + 1e-9)
    assert len(model["eigenvalues"]["before"]) == len(after)
    assert len(model["metrics"]["rollout_rmse_pos"]) == 12
    assert set(model["metrics"]["rmse"]) == {"px", "py", "yaw", "vx", "vy", "wz"}
    assert model["transitions"]["train"] > 0 and model["fit_seconds"] > 0

    summary = {m["id"]: m for m in client.get("/v1/models").json()["items"]}[model_id]
    assert "A" not in summary and summary["label"] == model["label"]

    r = client.get(f"/v1/models/{model_id}/download")
    assert r.status_code == 200
    assert r.headers["content-type"] == "application/octet-stream"
    assert f"{model_id}.npz" in r.headers["content-disposition"]
    with np.load(io.BytesIO(r.content), allow_pickle=False) as npz:
        assert "A" in npz.files

    state = {"px": 1.0, "py": 2.0, "yaw": 0.3, "vx": 0.2, "vy": 0.0, "wz": 0.1, "phase": 0.25}
    r = client.post(
        f"/v1/models/{model_id}/predict", json={"state": state, "commands": [[0.5, 0, 0.1]] * 5}
    )
    assert r.status_code == 200, r.text
    states = r.json()["states"]
    assert len(states) == 6
    assert states[0]["px"] == pytest.approx(1.0) and states[0]["yaw"] == pytest.approx(0.3)
    assert all(
        np.isfinite([s[k] for k in ("px", "py", "yaw", "vx", "vy", "wz")]).all() for s in states
    )

    r = client.post(f"/v1/models/{model_id}/predict", json={"state": state, "commands": [[1, 2]]})
    assert r.status_code == 422 and r.json()["detail"]["field"] == "commands[0]"

    assert client.delete(f"/v1/models/{model_id}").status_code == 204
    assert client.get(f"/v1/models/{model_id}").status_code == 404
    assert (
        client.post(
            f"/v1/models/{model_id}/predict", json={"state": state, "commands": [[0, 0, 0]]}
        ).status_code
        == 404
    )
    assert client.delete(f"/v1/logs/{logs[0]['id']}").status_code == 204
    assert client.get(f"/v1/logs/{logs[0]['id']}").status_code == 404


def test_multipart_upload_and_fit_in_one_request(client: httpx.Client) -> None:
    files = [
        ("file", ("r1.csv", csv_bytes(synthetic_trajectory(20)), "text/csv")),
        ("file", ("r2.npz", npz_bytes(synthetic_trajectory(21)), "application/octet-stream")),
        ("file", ("r3.csv", csv_bytes(synthetic_trajectory(22)), "text/csv")),
    ]
    spec = {"model": {"kind": "se2_koopman", "poly_degree": 2}, "dt": 0.5, "window": 8}
    r = client.post("/v1/fits/upload", files=files, data={"spec": json.dumps(spec)})
    assert r.status_code == 202, r.text
    log_ids = r.json()["log_ids"]
    assert len(log_ids) == 3
    for log_id in log_ids:
        assert client.get(f"/v1/logs/{log_id}").status_code == 200
    job = wait_job(client, r.json()["job_id"])
    assert job["status"] == "succeeded", job["error"]
    assert job["request"]["dataset"]["window"] == 8
    model = client.get(f"/v1/models/{job['model_id']}").json()
    assert model["kind"] == "se2_koopman" and model["log_ids"] == log_ids


def test_multipart_with_one_bad_file_stores_nothing(client: httpx.Client) -> None:
    before = len(client.get("/v1/logs").json()["items"])
    bad = synthetic_trajectory(30, duration=3.0).to_arrays()
    bad["vy"][4] = np.nan
    files = [
        ("file", ("ok.csv", csv_bytes(synthetic_trajectory(31, duration=3.0)))),
        ("file", ("bad.csv", csv_bytes(bad))),
    ]
    r = client.post("/v1/fits/upload", files=files, data={"spec": "{}"})
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert detail["field"] == "file[1].vy" and "row 5" in detail["message"]
    assert len(client.get("/v1/logs").json()["items"]) == before


def test_multipart_on_the_json_path_still_works_but_is_deprecated(client: httpx.Client) -> None:
    files = [("file", (f"d{i}.csv", csv_bytes(synthetic_trajectory(35 + i, duration=3.0))))
             for i in range(2)]
    r = client.post("/v1/fits", files=files, data={"spec": json.dumps({"window": 4})})
    assert r.status_code == 202, r.text
    assert r.headers["deprecation"] == "true"
    assert "/v1/fits/upload" in r.headers["link"]
    assert "deprecation" not in client.post("/v1/fits", json={"logs": r.json()["log_ids"],
                                                               "window": 4}).headers


def test_each_operation_refuses_the_other_content_type(client: httpx.Client) -> None:
    r = client.post("/v1/fits/upload", json={"logs": []})
    assert r.status_code == 415, r.text
    detail = r.json()["detail"]
    assert detail["field"] == "content-type" and "/v1/fits" in detail["message"]
    r = client.post("/v1/sweeps", content=b"x", headers={"content-type": "text/plain"})
    assert r.status_code == 422 and "/v1/sweeps/upload" in r.json()["detail"]["message"]


def test_one_log_fits_without_a_validation_split_and_says_so(client: httpx.Client) -> None:
    log = _upload(client, "one.csv", csv_bytes(synthetic_trajectory(43, duration=20.0)))
    r = client.post("/v1/fits", json={"logs": [log["id"]], "model": {"kind": "linear"},
                                      "window": 8})
    assert r.status_code == 202, r.text
    assert any("without a validation split" in n for n in r.json()["notes"])
    job = wait_job(client, r.json()["job_id"])
    assert job["status"] == "succeeded", job["error"]
    assert job["request"]["dataset"]["validation_fraction"] == 0.0
    model = client.get(f"/v1/models/{job['model_id']}").json()
    assert model["metrics"]["split"] == "train"
    # asked for explicitly, a split of one log is refused at once, naming the field
    r = client.post("/v1/fits", json={"logs": [log["id"]], "validation_fraction": 0.3})
    assert r.status_code == 422
    assert r.json()["detail"]["field"] == "validation_fraction"


def test_log_too_short_for_one_window_fails_the_job(client: httpx.Client) -> None:
    short = _upload(client, "short.csv", csv_bytes(synthetic_trajectory(40, duration=3.0)))
    r = client.post("/v1/fits", json={"logs": [short["id"]], "model": {"kind": "linear"}})
    assert r.status_code == 202, r.text
    job = wait_job(client, r.json()["job_id"])
    assert job["status"] == "failed"
    assert job["error"] and not job["error"].startswith("internal error")


def test_validation_errors_name_the_field(client: httpx.Client) -> None:
    log = _upload(client, "v.csv", csv_bytes(synthetic_trajectory(41, duration=3.0)))
    cases = [
        ({"logs": [log["id"]], "model": {"poly_degree": 7}}, "model.poly_degree"),
        ({"logs": [log["id"]], "model": {"kind": "transformer"}}, "model.kind"),
        ({"logs": [log["id"]], "dt": -1}, "dt"),
        ({"logs": [log["id"]], "windw": 3}, "windw"),
        ({"logs": []}, "logs"),
        ({"logs": [log["id"], log["id"]]}, "logs[1]"),
    ]
    for body, field in cases:
        r = client.post("/v1/fits", json=body)
        assert r.status_code == 422, (body, r.text)
        assert r.json()["detail"]["field"] == field, (body, r.json())
    r = client.post("/v1/fits", content=b"{nope", headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"]["field"] == "body"
    r = client.post("/v1/fits", files={"file": ("x.csv", b"t\n")}, data={"spec": "{bad"})
    assert r.status_code == 422 and r.json()["detail"]["field"] == "spec"


def test_unknown_ids_are_404(client: httpx.Client) -> None:
    log = _upload(client, "u.csv", csv_bytes(synthetic_trajectory(42, duration=3.0)))
    r = client.post("/v1/fits", json={"logs": [log["id"], "log_000000000000"]})
    assert r.status_code == 404
    assert r.json()["detail"]["field"] == "logs[1]"
    r = client.post("/v1/sweeps", json={"logs": [log["id"], log["id"][:-1] + "x", "../x"]})
    assert r.status_code in (404, 422)
    for path in (
        "/v1/logs/log_000000000000",
        "/v1/models/mdl_000000000000",
        "/v1/jobs/job_000000000000",
        "/v1/logs/..%2F..%2Fetc%2Fpasswd",
        "/v1/models/..%2Fx",
        "/v1/models/..%2Fx/download",
        "/v1/jobs/..%2Fx",
        "/v1/logs/x",
    ):
        r = client.get(path)
        assert r.status_code == 404, (path, r.text)
        assert r.json()["detail"]["code"] == "not_found"
    assert client.delete("/v1/models/..%2Fx").status_code == 404
    assert client.delete("/v1/logs/log_000000000000").status_code == 404


def test_sweep_returns_sorted_leaderboard(client: httpx.Client) -> None:
    files = [
        ("file", (f"s{i}.csv", csv_bytes(synthetic_trajectory(50 + i, duration=20.0))))
        for i in range(3)
    ]
    # a short MLP keeps the test quick; the grid itself is the core's
    spec = {"model": {"epochs": 3, "max_train_samples": 2000}, "window": 8}
    r = client.post("/v1/sweeps/upload", files=files, data={"spec": json.dumps(spec)})
    assert r.status_code == 202, r.text
    job = wait_job(client, r.json()["job_id"])
    assert job["status"] == "succeeded", job["error"]
    board = job["leaderboard"]
    assert len(board) == len(job["model_ids"]) > 10
    scores = [row["rmse_phys"] for row in board]
    assert scores == sorted(scores)
    assert board[0]["model_id"] == job["model_ids"][0] == job["model_id"]
    kinds = {row["kind"] for row in board}
    assert {"koopman", "linear", "integrator", "mlp", "se2_koopman"} <= kinds
    assert client.get(f"/v1/models/{job['model_ids'][-1]}").status_code == 200


@pytest.mark.parametrize("kind", ["integrator", "component_linear"])
def test_kinds_without_lifting_have_null_or_plain_matrices(client: httpx.Client, kind: str) -> None:
    files = [
        ("file", (f"k{i}.npz", npz_bytes(synthetic_trajectory(60 + i, duration=20.0))))
        for i in range(2)
    ]
    spec = {"model": {"kind": kind}, "window": 8, "validation_fraction": 0.5}
    r = client.post("/v1/fits/upload", files=files, data={"spec": json.dumps(spec)})
    assert r.status_code == 202, r.text
    job = wait_job(client, r.json()["job_id"])
    assert job["status"] == "succeeded", job["error"]
    model = client.get(f"/v1/models/{job['model_id']}").json()
    assert model["kind"] == kind
    if kind == "integrator":
        assert model["A"] is None or isinstance(model["A"], list)
    state = {"px": 0, "py": 0, "yaw": 1.0, "vx": 0.5, "vy": 0, "wz": 0}
    r = client.post(
        f"/v1/models/{job['model_id']}/predict",
        json={"state": state, "commands": [[0.5, 0, 0]] * 3},
    )
    assert r.status_code == 200, r.text
    assert len(r.json()["states"]) == 4
