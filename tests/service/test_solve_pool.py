"""SolvePool: sessions' solves in real child processes (``python -m service.solve_pool``).

Every test starts real children and talks to them over the real socket; the solves are the
real controller's, compared with the same solve in this process. Failures are real too: a
child stopped (SIGSTOP) or killed (SIGKILL) by the test, a server process killed with its
children alive.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

import numpy as np
import pytest

from service.errors import InvalidInput, SolverError
from service.geometry import Circle
from service.koopman.fitting import run_fit
from service.koopman.models import DynamicsModel
from service.koopman.spec import DatasetSpec, ModelSpec
from service.mpc.problem import FootprintCircle, MPCRequest
from service.sessions import SessionConfig, SessionManager, run_mpc
from service.solve_pool import SolvePool
from tests.helpers import ROOT, synthetic_trajectory

T = TypeVar("T")


@pytest.fixture(scope="module")
def model() -> DynamicsModel:
    trajs = [synthetic_trajectory(s, duration=30.0) for s in (1, 2)]
    spec = ModelSpec(kind="se2_koopman", phase=False)
    return run_fit(trajs, spec, DatasetSpec(window=8, rollout_horizon=4)).model


def _config(model: DynamicsModel) -> SessionConfig:
    return SessionConfig(model_id="mdl_000000000001", model=model, bounds=(0.0, 0.0, 4.0, 3.0),
                         goal=(3.5, 1.5), obstacles=(Circle((2.0, 1.5), 0.4),),
                         footprint=(FootprintCircle((0.0, 0.0), 0.2),), horizon=6)


def _state(x: float, y: float) -> np.ndarray:
    return np.array([x, y, 0.0, 0.1, 0.0, 0.0, np.nan])


def _run(body: Callable[[SolvePool], Awaitable[T]], workers: int = 1, **kw: Any) -> T:
    """``body(pool)`` on a fresh event loop with a started pool whose children are ready."""
    async def main() -> T:
        pool = SolvePool(workers, **kw)
        pool.start()
        try:
            await _until(lambda: pool.ready == workers, 60.0)
            return await body(pool)
        finally:
            pool.close()
    return asyncio.run(main())


async def _until(cond: Callable[[], bool], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "timed out waiting"
        await asyncio.sleep(0.02)


def _tick(mgr: SessionManager, session_id: str, state: np.ndarray) -> dict[str, Any]:
    return mgr.begin_tick(mgr.get(session_id), state)


class _One:
    """One planned session, its first tick, and its constant fields as the pool asks for
    them (``sent`` counts the asks)."""

    def __init__(self, model: DynamicsModel) -> None:
        self.mgr = SessionManager(4, 60.0)
        self.cfg = _config(model)
        self.sid = self.mgr.create(self.cfg, start=(0.5, 1.5)).id
        self.tick = _tick(self.mgr, self.sid, _state(0.5, 1.5))
        self.sent = 0

    def fields(self) -> tuple[str, dict[str, Any]]:
        self.sent += 1
        return self.cfg.model_id, self.mgr.static_request(self.cfg)


def test_a_pooled_solve_is_the_same_solve_as_in_process(model: DynamicsModel) -> None:
    """Ticks of two sessions, solved in the child and here: the same commands to the bit,
    also once the child holds the sessions' fields (the second round sends only the tick)."""
    mgr = SessionManager(4, 60.0)
    cfg = _config(model)
    ids = [mgr.create(cfg, start=(0.5, 1.5)).id, mgr.create(cfg, start=(0.5, 1.0)).id]
    fields = (cfg.model_id, mgr.static_request(cfg))
    opened: list[str] = []

    def give(key: str) -> Callable[[], tuple[str, dict[str, Any]]]:
        def f() -> tuple[str, dict[str, Any]]:
            opened.append(key)
            return fields
        return f

    async def body(pool: SolvePool) -> None:
        for x in (0.5, 0.6, 0.7):
            for sid in ids:
                tick = _tick(mgr, sid, _state(x, 1.5))
                here = run_mpc(MPCRequest(**mgr.static_request(cfg), **tick))
                answer = await pool.solve(sid, give(sid), tick)
                assert answer is not None
                there, solve_s = answer
                assert there.status == here.status
                np.testing.assert_array_equal(there.commands, here.commands)
                np.testing.assert_array_equal(there.predicted, here.predicted)
                assert 0.0 < solve_s < 5.0
        assert sorted(opened) == sorted(ids)  # each session's fields sent once

    _run(body, workers=2)


def test_an_error_in_the_child_comes_back_as_ours(model: DynamicsModel) -> None:
    """The controller's InvalidInput (a state of the wrong length), raised in the child,
    reaches the caller with its class, message and field, and the child keeps serving."""
    mgr = SessionManager(4, 60.0)
    cfg = _config(model)
    sid = mgr.create(cfg, start=(0.5, 1.5)).id
    tick = _tick(mgr, sid, _state(0.5, 1.5))
    want = None
    try:
        run_mpc(MPCRequest(**mgr.static_request(cfg), **{**tick, "state": np.zeros(3)}))
    except InvalidInput as exc:
        want = exc
    assert want is not None

    async def body(pool: SolvePool) -> None:
        fields = lambda: (cfg.model_id, mgr.static_request(cfg))  # noqa: E731
        with pytest.raises(InvalidInput) as err:
            await pool.solve(sid, fields, {**tick, "state": np.zeros(3)})
        assert (err.value.message, err.value.field) == (want.message, want.field)
        assert await pool.solve(sid, fields, tick) is not None

    _run(body)


def test_a_child_that_dies_fails_its_solves_and_is_replaced(model: DynamicsModel) -> None:
    """A child killed with a solve pending: that solve fails with SolverError (503), none is
    retried in the server, a new child starts and takes the session (fields sent again)."""
    one = _One(model)
    sid, tick, fields = one.sid, one.tick, one.fields

    async def body(pool: SolvePool) -> None:
        assert await pool.solve(sid, fields, tick) is not None
        (old,) = pool.pids()
        os.kill(old, signal.SIGSTOP)  # it cannot answer before it dies
        pending = asyncio.ensure_future(pool.solve(sid, fields, tick))
        await asyncio.sleep(0.1)
        os.kill(old, signal.SIGKILL)
        with pytest.raises(SolverError, match="solver process exited"):
            await pending
        assert await pool.solve(sid, fields, tick) is None  # no child yet: caller solves
        await _until(lambda: pool.ready == 1, 60.0)
        assert pool.pids() != [old]
        assert await pool.solve(sid, fields, tick) is not None
        assert one.sent == 2

    _run(body)


def test_a_child_lost_while_a_session_is_opened_hands_the_solve_back(
        model: DynamicsModel) -> None:
    """The child dies before the loop has seen it go; the next solve's write of a session's
    fields fails: that solve is handed back (None) at once, not left waiting for an answer
    until the reply timeout, and the child is replaced."""
    one = _One(model)

    async def body(pool: SolvePool) -> None:
        (old,) = pool.pids()
        os.kill(old, signal.SIGKILL)
        time.sleep(0.3)  # blocking on purpose: the loop does not run its reader meanwhile
        t0 = time.monotonic()
        assert await pool.solve(one.sid, one.fields, one.tick) is None
        assert time.monotonic() - t0 < 1.0
        await _until(lambda: pool.ready == 1, 60.0)
        assert pool.pids() != [old]
        assert await pool.solve(one.sid, one.fields, one.tick) is not None

    _run(body, reply_timeout_s=5.0)


def test_a_child_that_does_not_answer_is_killed_and_replaced(model: DynamicsModel) -> None:
    """A stuck child (SIGSTOP): the solve fails after reply_timeout_s, the child is killed."""
    one = _One(model)
    sid, tick, fields = one.sid, one.tick, one.fields

    async def body(pool: SolvePool) -> None:
        (old,) = pool.pids()
        os.kill(old, signal.SIGSTOP)
        t0 = time.monotonic()
        with pytest.raises(SolverError, match=r"did not answer in 0\.5 s"):
            await pool.solve(sid, fields, tick)
        assert 0.4 < time.monotonic() - t0 < 5.0
        await _until(lambda: pool.ready == 1, 60.0)
        assert pool.pids() != [old]
        with pytest.raises(ProcessLookupError):  # killed and reaped
            os.kill(old, 0)
        assert await pool.solve(sid, fields, tick) is not None

    _run(body, reply_timeout_s=0.5)


def test_a_full_queue_hands_the_solve_back(model: DynamicsModel) -> None:
    """At max_pending solves waiting, the next is not queued (None: the caller solves)."""
    one = _One(model)
    sid, tick, fields = one.sid, one.tick, one.fields

    async def body(pool: SolvePool) -> None:
        (pid,) = pool.pids()
        os.kill(pid, signal.SIGSTOP)
        try:
            waiting = [asyncio.ensure_future(pool.solve(sid, fields, tick)) for _ in range(2)]
            await asyncio.sleep(0.05)
            assert await pool.solve(sid, fields, tick) is None
        finally:
            os.kill(pid, signal.SIGCONT)
        assert all(r is not None for r in await asyncio.gather(*waiting))

    _run(body, max_pending=2)


def test_forgotten_sessions_are_dropped_in_the_child(model: DynamicsModel) -> None:
    """A deleted session's fields leave the child (the next solve of that id sends them
    again); forget() from another thread is safe."""
    one = _One(model)
    sid, tick, fields = one.sid, one.tick, one.fields

    async def body(pool: SolvePool) -> None:
        assert await pool.solve(sid, fields, tick) is not None
        await asyncio.to_thread(pool.forget, sid)
        await asyncio.sleep(0.05)  # the loop runs the forget
        assert await pool.solve(sid, fields, tick) is not None
        assert one.sent == 2

    _run(body)


def test_the_session_manager_uses_the_pool_only_when_the_loop_is_busy(
        model: DynamicsModel) -> None:
    """step_async: with pool_load 0 every cheap tick is solved in the child, with 1 none is;
    the answers are the same; a deleted session is forgotten by the pool."""
    cfg = _config(model)

    async def body(pool: SolvePool) -> None:
        calls: list[str] = []
        real = pool.solve

        async def spy(key: str, fields: Any, tick: dict[str, Any]) -> Any:
            calls.append(key)
            return await real(key, fields, tick)

        pool.solve = spy  # type: ignore[method-assign]
        answers = []
        for load in (0.0, 1.0):
            mgr = SessionManager(4, 60.0, pool=pool, pool_load=load)
            sid = mgr.create(cfg, start=(0.5, 1.5)).id
            r = await mgr.step_async(sid, _state(0.5, 1.5))
            assert r is not None
            answers.append(r.result.commands)
            assert mgr.get(sid).steps == 1
            mgr.delete(sid)
        assert len(calls) == 1
        np.testing.assert_array_equal(answers[0], answers[1])

    _run(body)


def test_children_die_with_their_server() -> None:
    """A process holding a pool, SIGKILLed (no cleanup runs): its children exit on their own."""
    script = textwrap.dedent("""
        import asyncio, sys
        from service.solve_pool import SolvePool
        async def main():
            pool = SolvePool(2)
            pool.start()
            while pool.ready < 2:
                await asyncio.sleep(0.02)
            print(*pool.pids(), flush=True)
            await asyncio.sleep(600)
        asyncio.run(main())
    """)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, env=env,
                            text=True)
    try:
        assert proc.stdout is not None
        pids = [int(p) for p in proc.stdout.readline().split()]
        assert len(pids) == 2
        for pid in pids:
            os.kill(pid, 0)  # alive
        proc.kill()
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10
        alive = set(pids)
        while alive and time.monotonic() < deadline:
            for pid in list(alive):
                try:
                    os.kill(pid, 0)
                    # a zombie counts as gone: it has exited, its reaper (init) is not ours
                    with open(f"/proc/{pid}/stat") as f:
                        if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                            alive.discard(pid)
                except (ProcessLookupError, FileNotFoundError):
                    alive.discard(pid)
            time.sleep(0.05)
        assert not alive, f"children {sorted(alive)} outlived their server"
    finally:
        if proc.poll() is None:
            proc.kill()
