"""Bearer-token auth (issue 6): off by default; when on, 401 without, 403 with a wrong token,
every endpoint but /healthz protected (routes added later included), constant-time compare."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest
from pydantic import ValidationError

from service.api.auth import bearer_token, token_matches
from service.core.config import Settings
from tests.helpers import csv_bytes, running_server, synthetic_trajectory

TOKENS = ("tok-alpha-0123456789abcdef", "tok-bravo-fedcba9876543210")


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    env = {"KOOPNAV_TOKEN": ",".join(TOKENS)}
    with running_server(tmp_path_factory.mktemp("store"), env=env) as base:
        yield base


def _auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_settings_split_comma_separated_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("KOOPNAV_TOKEN", f" {TOKENS[0]} ,{TOKENS[1]},")
    assert Settings().tokens == TOKENS
    monkeypatch.delenv("KOOPNAV_TOKEN")
    assert Settings().tokens == ()
    with pytest.raises(ValidationError, match="16 characters"):
        Settings(tokens=("short",))


def test_header_parsing_and_compare() -> None:
    assert bearer_token([(b"authorization", b"Bearer abc")]) == b"abc"
    assert bearer_token([(b"authorization", b"bearer   abc ")]) == b"abc"
    assert bearer_token([(b"authorization", b"Basic abc")]) is None
    assert bearer_token([(b"authorization", b"Bearer ")]) is None
    assert bearer_token([]) is None
    toks = [t.encode() for t in TOKENS]
    assert token_matches(toks[1], toks) and not token_matches(b"tok-alpha", toks)
    assert not token_matches(b"x", [])


def test_healthz_is_open(secured: str) -> None:
    r = httpx.get(f"{secured}/healthz")
    assert r.status_code == 200 and r.json()["status"] == "ok"


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", "/v1/logs"),
        ("GET", "/v1/models"),
        ("GET", "/v1/jobs"),
        ("GET", "/v1/logs/log_000000000000"),
        ("POST", "/v1/fits"),
        ("POST", "/v1/models/mdl_000000000000/predict"),
        ("GET", "/openapi.json"),
        ("GET", "/docs"),
        ("GET", "/no/such/route"),  # unknown paths too: nothing about the API leaks
        ("GET", "/healthz/"),  # only the exact public path is open
    ],
)
def test_every_other_endpoint_needs_a_token(secured: str, method: str, path: str) -> None:
    r = httpx.request(method, f"{secured}{path}", json={})
    assert r.status_code == 401, r.text
    assert r.headers["www-authenticate"].startswith("Bearer")
    assert r.json()["detail"]["code"] == "unauthorized"
    assert r.json()["detail"]["field"] == "Authorization"

    for bad in ({"Authorization": "Basic dXNlcjpwYXNz"}, {"Authorization": "Bearer"}):
        assert httpx.request(method, f"{secured}{path}", headers=bad).status_code == 401

    r = httpx.request(method, f"{secured}{path}", json={}, headers=_auth(TOKENS[0] + "x"))
    assert r.status_code == 403, r.text
    assert r.json()["detail"] == {
        "code": "forbidden",
        "message": "the bearer token is not valid for this service",
        "field": "Authorization",
    }


def test_any_configured_token_is_accepted(secured: str) -> None:
    for token in TOKENS:
        r = httpx.get(f"{secured}/v1/logs", headers=_auth(token))
        assert r.status_code == 200, r.text
    r = httpx.post(
        f"{secured}/v1/logs",
        files={"file": ("a.csv", csv_bytes(synthetic_trajectory(1, duration=2.0)))},
        headers=_auth(TOKENS[1]),
    )
    assert r.status_code == 201, r.text
    assert httpx.get(f"{secured}/openapi.json", headers=_auth(TOKENS[0])).status_code == 200


def test_refused_upload_stores_nothing(secured: str) -> None:
    before = httpx.get(f"{secured}/v1/logs", headers=_auth(TOKENS[0])).json()["items"]
    data = csv_bytes(synthetic_trajectory(2, duration=2.0))
    assert httpx.post(f"{secured}/v1/logs", files={"file": ("a.csv", data)}).status_code == 401
    r = httpx.post(
        f"{secured}/v1/logs", files={"file": ("a.csv", data)}, headers=_auth("nope" * 5)
    )
    assert r.status_code == 403
    after = httpx.get(f"{secured}/v1/logs", headers=_auth(TOKENS[0])).json()["items"]
    assert after == before


def test_auth_off_by_default(client: httpx.Client) -> None:
    """The shared server runs without KOOPNAV_TOKEN: no header needed, a stray one ignored."""
    assert client.get("/v1/logs").status_code == 200
    assert client.get("/v1/logs", headers=_auth("whatever-whatever")).status_code == 200
    assert client.get("/openapi.json").status_code == 200
