"""service.api.server: uvicorn's access log under the CLI's default log level.

A real server started as a user starts it (no ``--log-level``), its stdout (where uvicorn
writes the access log) captured: successful session steps are not logged, everything else
is, a failed step included."""

from __future__ import annotations

import logging
from pathlib import Path

import httpx
import pytest

from service.api.server import QuietSteps, quiet_steps
from tests.helpers import fit_over_http, spawn_server, stop_server

STATE = {"px": 1.0, "py": 1.0, "yaw": 0.0, "vx": 0.0, "vy": 0.0, "wz": 0.0, "phase": 0.3}


def test_the_default_server_does_not_log_each_successful_step(tmp_path: Path) -> None:
    out = tmp_path / "stdout"
    with out.open("wb") as sink:
        proc, base = spawn_server(tmp_path / "store", log_level=None, stdout=sink)
        try:
            with httpx.Client(base_url=base, timeout=60) as c:
                model_id = fit_over_http(c, {"kind": "linear"}, seeds=(70,), duration=20.0)
                r = c.post("/v1/sessions", json={"model_id": model_id, "bounds": [0, 0, 6, 4],
                                                 "start": [1, 1], "goal": [5, 3]})
                assert r.status_code == 201, r.text
                sid = r.json()["id"]
                for _ in range(5):
                    assert c.post(f"/v1/sessions/{sid}/step",
                                  json={"state": STATE}).status_code == 200
                assert c.post("/v1/sessions/ses_000000000000/step",
                              json={"state": STATE}).status_code == 404
                assert c.get(f"/v1/sessions/{sid}").json()["steps"] == 5
        finally:
            stop_server(proc)
    log = out.read_text()
    assert '"POST /v1/sessions HTTP/1.1" 201' in log, log[-2000:]
    assert f'"GET /v1/sessions/{sid} HTTP/1.1" 200' in log
    assert '"POST /v1/sessions/ses_000000000000/step HTTP/1.1" 404' in log
    assert "/step HTTP/1.1\" 200" not in log


def _record(method: str, path: str, status: int) -> logging.LogRecord:
    return logging.LogRecord("uvicorn.access", logging.INFO, __file__, 1,
                             '%s - "%s %s HTTP/%s" %d',
                             ("127.0.0.1:5000", method, path, "1.1", status), None)


@pytest.mark.parametrize(("method", "path", "status", "kept"), [
    ("POST", "/v1/sessions/ses_0123456789ab/step", 200, False),
    ("POST", "/v1/sessions/ses_0123456789ab/step?x=1", 200, False),
    ("POST", "/v1/sessions/ses_0123456789ab/step", 409, True),
    ("POST", "/v1/sessions/ses_0123456789ab/step", 503, True),
    ("GET", "/v1/sessions/ses_0123456789ab/step", 200, True),
    ("POST", "/v1/sessions", 201, True),
    ("POST", "/v1/sessions/a/b/step", 200, True),
    ("POST", "/v1/mpc", 200, True),
])
def test_quiet_steps_keeps_all_but_successful_steps(method: str, path: str, status: int,
                                                     kept: bool) -> None:
    assert QuietSteps().filter(_record(method, path, status)) is kept


def test_quiet_steps_is_off_at_debug_and_attached_once() -> None:
    logger = logging.getLogger("uvicorn.access")
    before = list(logger.filters)
    try:
        for f in before:
            logger.removeFilter(f)
        quiet_steps("debug")
        assert not logger.filters
        quiet_steps("info")
        quiet_steps("warning")
        assert sum(isinstance(f, QuietSteps) for f in logger.filters) == 1
    finally:
        for f in list(logger.filters):
            logger.removeFilter(f)
        for f in before:
            logger.addFilter(f)
