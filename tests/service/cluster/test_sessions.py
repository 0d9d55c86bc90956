"""RedisSessions against a real redis-server: two "replicas" (two managers on one Redis) step
one session exactly as one in-memory manager would; ordering by compare-and-set; TTL expiry;
the cluster-wide cap; Redis down is 503."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from service.cluster.redis_conn import connect
from service.cluster.sessions import RedisSessions
from service.errors import Conflict, LimitExceeded, NotFound, Unavailable
from service.geometry import Circle
from service.koopman.fitting import run_fit
from service.koopman.models import DynamicsModel
from service.koopman.spec import DatasetSpec, ModelSpec
from service.mpc.problem import FootprintCircle
from service.sessions import SessionConfig, SessionManager
from tests.helpers import redis_server, synthetic_trajectory

START, GOAL = (0.5, 1.5), (3.5, 1.5)


@pytest.fixture(scope="module")
def redis_url(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    with redis_server(tmp_path_factory.mktemp("redis")) as url:
        yield url


@pytest.fixture(scope="module")
def model() -> DynamicsModel:
    trajs = [synthetic_trajectory(s, duration=30.0) for s in (1, 2)]
    spec = ModelSpec(kind="koopman", poly_degree=2, phase=False)
    return run_fit(trajs, spec, DatasetSpec(window=8, rollout_horizon=4)).model


def _config(model: DynamicsModel) -> SessionConfig:
    return SessionConfig(model_id="mdl_000000000001", model=model, bounds=(0.0, 0.0, 4.0, 3.0),
                         goal=GOAL, obstacles=(Circle((2.0, 1.5), 0.4),),
                         footprint=(FootprintCircle((0.0, 0.0), 0.2),), horizon=6)


def _replica(url: str, model: DynamicsModel, prefix: str, loads: list[str] | None = None,
             **kw: Any) -> RedisSessions:
    """One "replica": its own Redis client, config cache and model loader (logged in
    ``loads``)."""
    def load(model_id: str) -> DynamicsModel:
        if loads is not None:
            loads.append(model_id)
        return model

    return RedisSessions(connect(url), load, kw.pop("max_sessions", 8), kw.pop("idle_s", 60.0),
                         prefix=prefix, **kw)


def _drive(step: Any, n: int = 25) -> list[np.ndarray]:
    """Step ``n`` ticks along a made-up trajectory; the first command of each answer."""
    out = []
    x, y = START
    for k in range(n):
        r = step(np.array([x, y, 0.02 * k, 0.3, 0.0, 0.0, np.nan]))
        out.append(np.asarray(r.result.commands)[0].copy())
        x, y = x + 0.05, y + 0.01 * np.sin(k)
    return out


def test_two_replicas_alternating_match_one_machine_exactly(redis_url: str,
                                                            model: DynamicsModel) -> None:
    b_loads: list[str] = []
    a = _replica(redis_url, model, "t1")
    b = _replica(redis_url, model, "t1", b_loads)
    local = SessionManager(8, 60.0)
    s_local = local.create(_config(model), START)
    s = a.create(_config(model), START)
    ticks = iter(range(1000))

    def alternate(state: np.ndarray) -> Any:
        return (a, b)[next(ticks) % 2].step(s.id, state)  # even ticks on a, odd on b

    shared = _drive(alternate)
    mine = _drive(lambda st: local.step(s_local.id, st))
    assert len(shared) == len(mine) == 25
    for u, v in zip(shared, mine, strict=True):
        assert u.tobytes() == v.tobytes()  # warm start and last command carried bit for bit
    got = b.get(s.id)
    assert got.steps == 25 and got.last_command.tobytes() == mine[-1].tobytes()
    assert b_loads == ["mdl_000000000001"]  # the config was decoded once on this replica


def test_concurrent_steps_of_one_session_are_serialised(redis_url: str,
                                                        model: DynamicsModel) -> None:
    a = _replica(redis_url, model, "t2")
    b = _replica(redis_url, model, "t2")
    s = a.create(_config(model), START)
    ok: list[int] = []
    conflicts: list[int] = []

    def run(mgr: RedisSessions) -> None:
        for _ in range(10):
            try:
                mgr.step(s.id, np.array([0.6, 1.5, 0.0, 0.2, 0.0, 0.0, np.nan]))
                ok.append(1)
            except Conflict:
                conflicts.append(1)

    threads = [threading.Thread(target=run, args=(m,)) for m in (a, b, a, b)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    # every answered step is in the state exactly once: none lost, none applied twice
    assert a.get(s.id).steps == len(ok) and len(ok) + len(conflicts) == 40 and ok
    version = a.redis.hget(f"t2:ses:{s.id}", "v")
    assert version is not None and int(version) == len(ok) + 1


def test_ttl_expiry_cap_and_delete_are_cluster_wide(redis_url: str,
                                                    model: DynamicsModel) -> None:
    a = _replica(redis_url, model, "t3", max_sessions=2, idle_s=0.4)
    b = _replica(redis_url, model, "t3", max_sessions=2, idle_s=0.4)
    s1 = a.create(_config(model), START)
    b.create(_config(model), START)
    with pytest.raises(LimitExceeded) as exc:
        a.create(_config(model), START)
    assert exc.value.retry_after >= 1 and len(b) == 2
    b.delete(s1.id)
    with pytest.raises(NotFound):
        a.get(s1.id)
    with pytest.raises(NotFound):
        a.delete(s1.id)
    time.sleep(0.6)  # past the idle timeout: Redis expired both keys by itself
    assert len(a) == 0 and a.redis.keys("t3:ses:*") == []
    a.create(_config(model), START)  # room again


def test_redis_down_is_unavailable(tmp_path: Path, model: DynamicsModel) -> None:
    with redis_server(tmp_path / "r") as url:
        mgr = _replica(url, model, "t4")
        s = mgr.create(_config(model), START)
    with pytest.raises(Unavailable, match="Redis"):
        mgr.get(s.id)
