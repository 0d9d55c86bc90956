"""The error mapping: one body shape, field paths, Retry-After, and no leaked 500s."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from pydantic import ValidationError

from service.api.errors import field_path
from service.core.config import Settings
from service.errors import LimitExceeded
from service.main import create_app


@pytest.fixture()
def app_client(tmp_path: Path) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(store=tmp_path)), raise_server_exceptions=False) as c:
        yield c


def test_field_path() -> None:
    assert field_path(("body", "model", "poly_degree")) == "model.poly_degree"
    assert field_path(("body", "logs", 2)) == "logs[2]"
    assert field_path(("body", "commands", 0, 1)) == "commands[0][1]"
    assert field_path(()) is None


def _app(client: TestClient) -> FastAPI:
    """The application behind a test client (typed as any ASGI app by Starlette)."""
    assert isinstance(client.app, FastAPI)
    return client.app


def test_unexpected_exception_is_generic_500(
    app_client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    def boom() -> None:
        raise RuntimeError("secret path /etc/x")

    monkeypatch.setattr(_app(app_client).state.store, "list_logs", boom)
    r = app_client.get("/v1/logs")
    assert r.status_code == 500
    assert r.json()["detail"]["code"] == "internal_error"
    assert "secret" not in r.text


def test_limit_exceeded_sets_retry_after(
    app_client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    def full() -> None:
        raise LimitExceeded("queue full", retry_after=7)

    monkeypatch.setattr(_app(app_client).state.jobs, "reservation", full)
    log = app_client.post("/v1/logs", files={"file": ("a.csv", _tiny_csv())}).json()["id"]
    r = app_client.post("/v1/fits", json={"logs": [log]})
    assert r.status_code == 429 and r.headers["retry-after"] == "7"
    assert r.json()["detail"]["code"] == "limit_exceeded"


def test_unknown_route_and_method_use_the_same_body(app_client: TestClient) -> None:
    r = app_client.get("/v1/nothing")
    assert r.status_code == 404 and r.json()["detail"]["code"] == "not_found"
    r = app_client.put("/v1/logs")
    assert r.status_code == 405 and r.json()["detail"]["code"] == "method_not_allowed"


def test_unsupported_content_type(app_client: TestClient) -> None:
    r = app_client.post("/v1/fits", content=b"x", headers={"content-type": "text/plain"})
    assert r.status_code == 422 and r.json()["detail"]["field"] == "content-type"


@pytest.mark.parametrize(
    "kwargs",
    [{"store": Path("/")}, {"max_fit_workers": 0}, {"max_upload_bytes": 10}, {"port": 0}],
)
def test_settings_refuse_unsafe_values(kwargs: dict) -> None:
    with pytest.raises(ValidationError):
        Settings(**kwargs)


def test_settings_from_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("KOOPNAV_STORE", str(tmp_path))
    monkeypatch.setenv("KOOPNAV_MAX_FIT_WORKERS", "2")
    s = Settings()
    assert s.store == tmp_path and s.max_fit_workers == 2
    assert s.max_upload_bytes == 64 * 1024 * 1024 and s.max_samples_per_log == 2_000_000


def _tiny_csv() -> bytes:
    rows = ["t,px,py,yaw,vx,vy,wz,cmd_vx,cmd_vy,cmd_wz"]
    rows += [f"{i * 0.02},0,0,0,0,0,0,0,0,0" for i in range(10)]
    return ("\n".join(rows) + "\n").encode()


def test_empty_store_setting_refused() -> None:
    with pytest.raises(ValidationError):
        Settings(store="")
