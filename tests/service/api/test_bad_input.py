"""Bad input against a real server (issue 6): every case answers a 4xx whose ``field`` (and
message) names the culprit, never a 500; refused uploads store nothing; the server keeps serving.

The server runs with small limits (upload bytes, samples, logs per fit, lift dimension) so the
limit cases are cheap to trigger.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest

from tests.helpers import csv_bytes, npz_bytes, running_server, synthetic_trajectory, wait_job

MAX_UPLOAD = 200_000
MAX_SAMPLES = 1000
MAX_LOGS = 2
MAX_LIFT = 40  # below Koopman Poly3+Cross+Trig (72), above SE2 Poly3+Cross+Trig (39)
STATE = {"px": 0.0, "py": 0.0, "yaw": 0.0, "vx": 0.0, "vy": 0.0, "wz": 0.0}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    env = {
        "KOOPNAV_MAX_UPLOAD_BYTES": str(MAX_UPLOAD),
        "KOOPNAV_MAX_SAMPLES_PER_LOG": str(MAX_SAMPLES),
        "KOOPNAV_MAX_LOGS_PER_FIT": str(MAX_LOGS),
        "KOOPNAV_MAX_LIFT_DIM": str(MAX_LIFT),
    }
    with running_server(tmp_path_factory.mktemp("store"), env=env) as base:
        yield base


def _small_log(seed: int, duration: float = 4.0) -> dict[str, np.ndarray]:
    return synthetic_trajectory(seed, duration=duration).to_arrays()


@pytest.fixture(scope="module")
def log_id(client: httpx.Client) -> str:
    r = client.post("/v1/logs", files={"file": ("ok.npz", npz_bytes(_small_log(1, 10.0)))})
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


@pytest.fixture(scope="module")
def model_id(client: httpx.Client, log_id: str) -> str:
    body = {"logs": [log_id], "model": {"kind": "integrator"}, "dt": 0.1, "window": 4,
            "validation_fraction": 0}
    r = client.post("/v1/fits", json=body)
    assert r.status_code == 202, r.text
    job = wait_job(client, r.json()["job_id"])
    assert job["status"] == "succeeded", job["error"]
    return str(job["model_id"])


def _stored(client: httpx.Client) -> list[str]:
    return sorted(m["id"] for m in client.get("/v1/logs").json()["items"])


def _check(r: httpx.Response, status: int | tuple[int, ...], field: str | None,
           *, in_message: str | None = None) -> dict[str, Any]:
    """Assert the status, the error body's shape, and that ``field`` / the message name it."""
    statuses = (status,) if isinstance(status, int) else status
    assert r.status_code in statuses, (r.status_code, r.text)
    detail = r.json()["detail"]
    assert set(detail) == {"code", "message", "field"}, detail
    if field is not None:
        assert detail["field"] == field, detail
        # the message names the field too (a dotted path may be shortened to its leaf)
        leaf = field.split(".")[-1].split("[")[0]
        message = detail["message"].lower().replace("-", " ").replace("_", " ")
        assert leaf.lower().replace("-", " ").replace("_", " ") in message, detail
    if in_message is not None:
        assert in_message in detail["message"], detail
    return detail


@pytest.fixture(autouse=True)
def _still_serving(client: httpx.Client) -> Iterator[None]:
    """After every case the server still answers."""
    yield
    assert client.get("/healthz").status_code == 200


# ---------------------------------------------------------------- JSON bodies


def _raw(client: httpx.Client, path: str, text: str) -> httpx.Response:
    return client.post(path, content=text.encode(), headers={"content-type": "application/json"})


def test_malformed_json(client: httpx.Client, model_id: str) -> None:
    _check(_raw(client, "/v1/fits", '{"logs": ['), 422, "body")
    d = _check(_raw(client, f"/v1/models/{model_id}/predict", '{"state": {'), 422, None)
    assert d["field"] == "body" and "JSON" in d["message"], d
    _check(_raw(client, "/v1/fits", "[1, 2]"), 422, "body")
    r = client.post("/v1/fits", content=b"logs=x", headers={"content-type": "text/plain"})
    _check(r, 422, "content-type")


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"logs": "log_000000000000"}, "logs"),
        ({"logs": [7]}, "logs[0]"),
        ({"model": {"poly_degree": "three"}}, "model.poly_degree"),
        ({"model": {"cross": "maybe"}}, "model.cross"),
        ({"model": []}, "model"),
        ({"window": 2.5}, "window"),
        ({"dt": "fast"}, "dt"),
    ],
)
def test_wrong_types_in_fit(client: httpx.Client, body: dict[str, Any], field: str) -> None:
    _check(client.post("/v1/fits", json=body), 422, field)


def test_wrong_types_in_predict(client: httpx.Client, model_id: str) -> None:
    url = f"/v1/models/{model_id}/predict"
    _check(client.post(url, json={"state": {**STATE, "px": "a"}, "commands": [[0, 0, 0]]}),
           422, "state.px")
    _check(client.post(url, json={"state": STATE, "commands": "fwd"}), 422, "commands")
    _check(client.post(url, json={"state": STATE}), 422, "commands")
    _check(client.post(url, json={"commands": [[0, 0, 0]]}), 422, "state")


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_nan_and_inf_literals_are_refused(
    client: httpx.Client, model_id: str, log_id: str, literal: str
) -> None:
    # Strict JSON has no NaN; Python's json module accepts these literals, so they must be
    # refused by validation, naming the field.
    url = f"/v1/models/{model_id}/predict"
    state = json.dumps(STATE).replace('"px": 0.0', f'"px": {literal}')
    _check(_raw(client, url, f'{{"state": {state}, "commands": [[0, 0, 0]]}}'), 422, "state.px")
    text = f'{{"state": {json.dumps(STATE)}, "commands": [[0, {literal}, 0]]}}'
    _check(_raw(client, url, text), 422, "commands[0][1]")
    _check(_raw(client, "/v1/fits", f'{{"logs": ["{log_id}"], "dt": {literal}}}'), 422, "dt")
    text = f'{{"logs": ["{log_id}"], "model": {{"ridge": {literal}}}}}'
    _check(_raw(client, "/v1/fits", text), 422, "model.ridge")
    text = f'{{"model": {{"ridge": {literal}}}}}'
    files = {"file": ("x.csv", csv_bytes(_small_log(3)))}
    before = _stored(client)
    _check(client.post("/v1/fits", files=files, data={"spec": text}), 422, "model.ridge")
    assert _stored(client) == before


@pytest.mark.parametrize(
    ("commands", "field"),
    [([[1, 2]], "commands[0]"), ([[0, 0, 0], [1, 2, 3, 4]], "commands[1]"), ([], "commands"),
     ([[0, 0, 0]] * 10_001, "commands")],
)
def test_wrong_vector_lengths(
    client: httpx.Client, model_id: str, commands: list[list[float]], field: str
) -> None:
    r = client.post(f"/v1/models/{model_id}/predict", json={"state": STATE, "commands": commands})
    _check(r, 422, field)


def test_overflowing_rollout_is_422_not_null(client: httpx.Client, log_id: str) -> None:
    # Found by schemathesis: finite but huge inputs overflowed to inf, answered as JSON null.
    body = {"logs": [log_id], "model": {"kind": "linear", "phase": False}, "dt": 0.1,
            "window": 4, "validation_fraction": 0}
    job = wait_job(client, client.post("/v1/fits", json=body).json()["job_id"])
    assert job["status"] == "succeeded", job["error"]
    url = f"/v1/models/{job['model_id']}/predict"
    # issue 14: such numbers are now refused at the boundary, naming the field and the bound
    r = client.post(url, json={"state": {**STATE, "px": 1.79e308, "vx": 1e308},
                               "commands": [[1e308, 0, 0]] * 3})
    _check(r, 422, "state.px", in_message="less than or equal to 1000000")
    # the largest accepted numbers roll out to finite states
    r = client.post(url, json={"state": {**STATE, "px": 1e6, "vx": 100.0},
                               "commands": [[100.0, -100.0, 100.0]] * 50})
    assert r.status_code == 200, r.text
    assert all(abs(s["px"]) < 1e300 for s in r.json()["states"])


def test_phase_out_of_range(client: httpx.Client, model_id: str) -> None:
    r = client.post(f"/v1/models/{model_id}/predict",
                    json={"state": {**STATE, "phase": 1.0}, "commands": [[0, 0, 0]]})
    _check(r, 422, "state.phase")


@pytest.mark.parametrize("dt", [0, 0.0, -0.5])
def test_zero_or_negative_dt(client: httpx.Client, log_id: str, dt: float) -> None:
    _check(client.post("/v1/fits", json={"logs": [log_id], "dt": dt}), 422, "dt")


def test_poly_degree_beyond_cap(client: httpx.Client, log_id: str) -> None:
    for degree in (0, 4, 7):
        body = {"logs": [log_id], "model": {"poly_degree": degree}}
        _check(client.post("/v1/fits", json=body), 422, "model.poly_degree")


def test_lift_dim_beyond_cap(client: httpx.Client, log_id: str) -> None:
    jobs_before = len(client.get("/v1/jobs").json()["items"])
    # Poly3+Cross+Trig PA: 72 > 40
    body: dict[str, Any] = {"logs": [log_id], "model": {"kind": "koopman"}}
    d = _check(client.post("/v1/fits", json=body), 422, "model.poly_degree")
    assert "72" in d["message"] and str(MAX_LIFT) in d["message"], d
    # the sweep's grid contains that model, whatever its base
    body = {"logs": [log_id], "model": {"kind": "se2_koopman", "poly_degree": 1}}
    _check(client.post("/v1/sweeps", json=body), 422, "model.poly_degree")
    # refused before anything is queued; a fit under the cap passes the check
    assert len(client.get("/v1/jobs").json()["items"]) == jobs_before
    body = {
        "logs": [log_id],
        "model": {"kind": "koopman", "poly_degree": 1, "trig": False, "cross": False},
        "dt": 0.1, "window": 4, "validation_fraction": 0,
    }
    assert client.post("/v1/fits", json=body).status_code == 202


def test_too_many_logs_per_fit(client: httpx.Client, log_id: str) -> None:
    files = [("file", (f"f{i}.npz", npz_bytes(_small_log(10 + i)))) for i in range(MAX_LOGS)]
    before = _stored(client)
    r = client.post("/v1/fits", files=files, data={"spec": json.dumps({"logs": [log_id]})})
    _check(r, 422, "logs", in_message=f"at most {MAX_LOGS}")
    assert _stored(client) == before


# ---------------------------------------------------------------- uploads


def _upload(client: httpx.Client, name: str, data: bytes) -> httpx.Response:
    return client.post("/v1/logs", files={"file": (name, data)})


def test_refused_uploads_store_nothing(client: httpx.Client) -> None:
    cols = _small_log(20)
    dup = {k: v.copy() for k, v in cols.items()}
    dup["t"][7] = dup["t"][6]
    pickled = npz_bytes({**cols, "vx": np.array([object()] * len(cols["t"]), dtype=object)})
    big = _small_log(21, duration=MAX_SAMPLES / 50.0)  # MAX_SAMPLES + 1 samples
    cases: list[tuple[str, bytes, int, str, str | None]] = [
        ("empty.csv", b"", 422, "file", "empty"),
        ("empty.npz", b"", 422, "file", "empty"),
        ("latin1.csv", csv_bytes(cols).replace(b"t,px", b"t\xe9,px", 1), 422, "file", "UTF-8"),
        ("dup.csv", csv_bytes(dup), 422, "t", "row 8"),
        ("dup.npz", npz_bytes(dup), 422, "t", "row 8"),
        ("pickle.npz", pickled, 422, "vx", "object"),
        ("big.npz", npz_bytes(big), 422, "file", f"at most {MAX_SAMPLES}"),
        ("junk.npz", b"PK\x03\x04" + b"\x00" * 100, 422, "file", "NPZ"),
        ("binary.csv", b"t,px\n\x00\x01\x02", 422, "file", None),
        ("header.csv", b"t,px,py\n", 422, "yaw", None),
    ]
    for name, data, status, field, message in cases:
        before = _stored(client)
        r = _upload(client, name, data)
        assert r.status_code == status, (name, r.text)
        detail = r.json()["detail"]
        assert detail["field"] == field, (name, detail)
        if message:
            assert message in detail["message"], (name, detail)
        assert _stored(client) == before, name
        assert client.get("/healthz").status_code == 200


def test_oversized_upload_is_413(client: httpx.Client) -> None:
    before = _stored(client)
    data = csv_bytes(_small_log(22, duration=20.0))
    assert len(data) > MAX_UPLOAD
    r = _upload(client, "huge.csv", data)
    _check(r, 413, "file", in_message=str(MAX_UPLOAD))
    files = [("file", (f"h{i}.npz", npz_bytes(_small_log(30 + i, duration=30.0))))
             for i in range(2)]
    spec = json.dumps({"model": {"kind": "integrator"}})
    _check(client.post("/v1/fits", files=files, data={"spec": spec}), 413, "file")
    assert _stored(client) == before


def test_csv_with_bom_is_accepted(client: httpx.Client) -> None:
    r = _upload(client, "bom.csv", b"\xef\xbb\xbf" + csv_bytes(_small_log(23)))
    assert r.status_code == 201, r.text
    assert r.json()["samples"] == 201


def test_missing_file_field(client: httpx.Client) -> None:
    _check(client.post("/v1/logs", data={"other": "x"}), 422, "file")
    _check(client.post("/v1/logs", json={"file": "x"}), 422, "file")


# ---------------------------------------------------------------- ids


@pytest.mark.parametrize(
    "path",
    [
        "/v1/logs/x",
        "/v1/logs/log_../../etc",
        "/v1/logs/%2e%2e%2fx",
        "/v1/logs/log_..%2F..%2Fetc%2Fpasswd",
        "/v1/models/%2e%2e%2f%2e%2e%2fetc%2fpasswd",
        "/v1/models/mdl_000000000000",
        "/v1/models/log_000000000000",  # an id of the wrong kind
        "/v1/models/%2e%2e%2fx/download",
        "/v1/jobs/%2e%2e",
        "/v1/jobs/job_0123456789AB",  # upper-case hex is not an id we make
    ],
)
def test_unknown_and_path_like_ids(client: httpx.Client, path: str) -> None:
    r = client.get(path)
    assert r.status_code in (404, 422), (path, r.text)
    assert r.json()["detail"]["code"] in ("not_found", "invalid_input"), r.text
    assert client.delete(path).status_code in (404, 405, 422)


def test_path_like_ids_in_bodies(client: httpx.Client) -> None:
    for bad in ("../x", "log_../../etc", "%2e%2e%2f", "/etc/passwd", ""):
        r = client.post("/v1/fits", json={"logs": [bad], "model": {"kind": "integrator"}})
        _check(r, (404, 422), "logs[0]")
    body = {"state": STATE, "commands": [[0, 0, 0]]}
    _check(client.post("/v1/models/x/predict", json=body), 404, "id")
    # %2F decodes to "/", so no route matches at all: still a 404 in our error format
    r = client.post("/v1/models/..%2Fx/predict", json=body)
    assert r.status_code == 404 and r.json()["detail"]["code"] == "not_found", r.text
