"""Cluster mode is opt-in: the single-machine service loads neither redis nor rq, and the
setting that turns it on is validated."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from pydantic import ValidationError

from service.core.config import Settings
from tests.helpers import ROOT


def test_the_single_machine_service_never_loads_redis_or_rq(tmp_path: object) -> None:
    code = (
        "import sys\n"
        "from fastapi.testclient import TestClient\n"
        "from service.core.config import Settings\n"
        "from service.main import create_app\n"
        f"app = create_app(Settings(store={str(tmp_path)!r}))\n"
        "with TestClient(app) as c:\n"
        "    assert c.get('/healthz').status_code == 200\n"
        "    assert type(app.state.sessions).__name__ == 'SessionManager'\n"
        "    assert type(app.state.jobs).__name__ == 'JobManager'\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('redis', 'rq')))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "KOOPNAV_REDIS_URL"}
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=120, env={**env, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"


def test_redis_url_setting() -> None:
    assert Settings(redis_url="").redis_url is None  # set but empty: off, as if unset
    assert Settings(redis_url=" redis://127.0.0.1:6379/0 ").redis_url == \
        "redis://127.0.0.1:6379/0"
    with pytest.raises(ValidationError, match="redis://"):
        Settings(redis_url="http://127.0.0.1:6379")
    with pytest.raises(ValidationError):
        Settings(redis_prefix="bad prefix with spaces")


def _worker(*args: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "KOOPNAV_REDIS_URL"}
    return subprocess.run([sys.executable, "-m", "service.cluster.worker", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=60,
                          env={**env, "PYTHONPATH": str(ROOT)})


def test_the_worker_needs_redis_and_refuses_an_owned_store(tmp_path: object) -> None:
    from pathlib import Path

    from models_store import Store

    store = Path(str(tmp_path)) / "store"
    r = _worker("--store", str(store))
    assert r.returncode == 2 and "KOOPNAV_REDIS_URL" in r.stderr
    owner = Store(store)
    owner.acquire_owner()  # a single-machine server owns it
    try:
        r = _worker("--store", str(store), "--redis-url", "redis://127.0.0.1:1/0")
    finally:
        owner.release_owner()
    assert r.returncode == 2 and "owned by a single-machine koopnav server" in r.stderr
