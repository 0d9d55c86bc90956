"""Sessions' MPC solves in child processes: capacity beyond one interpreter (issue 16).

One server process holds every session (the table, its cap, the locks, the path bookkeeping of
:class:`service.sessions.SessionManager`) and answers HTTP; with ``workers`` > 0 the QP solve
of a session's cheap ticks runs in one of ``workers`` child processes instead of on the event
loop. One interpreter holds the GIL for every step it serves (1.56 ms of CPU per step at 60
sessions, 0.94 s per second: issue 16's capacity measurement), so a second core only helps
when another process does part of each step.

Each session is pinned to one child (``crc32(id) % workers``). The child keeps the session's
constant request fields (:meth:`SessionManager.static_request`: the model, obstacles,
footprint, bounds ...) from the first solve on, under the session's id, so a tick sends only
what changes (state, reference window, last command, warm start: a few hundred bytes) and the
child's caches keyed on those objects (the obstacle set's packed data, the model's condensed
matrices) stay warm as they do in one process. The server tells the child when a session is
deleted or expires. Models are shared in a child by model id.

Protocol: length-prefixed pickles over a private ``socketpair`` (both ends ours; nothing else
can connect), answered in order. Parent -> child: ``("open", key, model_id, fields)``,
``("drop", key)``, ``("solve", key, tick)``; child -> parent: ``("ready",)`` once imported,
then per solve ``("ok", MPCResult, solve_s)`` or ``("err", KoopnavError)``. The server side is
non-blocking (the event loop's reader and writer callbacks), so a child that stops reading
cannot stall the loop; at most ``max_pending`` solves wait per child, beyond that (and while a
child is starting) :meth:`SolvePool.solve` answers None and the caller solves in process.

Failure: a child that dies, sends garbage or answers nothing for ``reply_timeout_s`` is killed;
the solves it held fail with :class:`SolverError` (HTTP 503, the client retries; a solve that
may have crashed a child is not retried in the server), and a new child starts, after a back-off
when they keep dying. A child dies with its server: ``PR_SET_PDEATHSIG`` (Linux) and EOF on its
socket, whichever comes first (``service.jobs.die_with_parent``, as the fit workers do).

Run as ``python -m service.solve_pool FD PARENT_PID`` by the pool only.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import pickle
import signal
import socket
import struct
import subprocess
import sys
import time
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from service.errors import KoopnavError, SolverError
from service.jobs import die_with_parent
from service.sessions import timed_solve

__all__ = ["MAX_FRAME_BYTES", "SolvePool"]

log = logging.getLogger("koopnav.solve_pool")

_HEADER = struct.Struct("!I")
#: largest message either side accepts: a session's constant fields with its obstacles (the
#: API caps their count) are well under 1 MB; a longer length is a corrupt stream
MAX_FRAME_BYTES = 64 * 2**20
#: children that die this soon after starting count towards the back-off
_FAST_DEATH_S = 10.0
_MAX_BACKOFF_S = 30.0


def _frame(obj: Any) -> bytes:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEADER.pack(len(data)) + data


# ---------------------------------------------------------------------------- the child


def _recv_exact(sock: socket.socket, n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(min(n - len(buf), 1 << 20))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def serve(sock: socket.socket) -> None:
    """The child's loop: read a message, act, answer solves; returns at EOF (server gone)."""
    fields: dict[str, dict[str, Any]] = {}
    models: dict[str, Any] = {}  # model id -> the one object every session of it shares
    users: dict[str, int] = {}
    model_of: dict[str, str] = {}
    #: sessions whose constant fields passed the controller's validation here (a solve of
    #: theirs returned): later solves check the tick's fields only
    checked: set[str] = set()
    sock.sendall(_frame(("ready",)))
    while True:
        head = _recv_exact(sock, _HEADER.size)
        if head is None:
            return
        (n,) = _HEADER.unpack(head)
        if n > MAX_FRAME_BYTES:
            return
        body = _recv_exact(sock, n)
        if body is None:
            return
        msg = pickle.loads(body)
        op = msg[0]
        if op == "open":
            _, key, model_id, kw = msg
            if key in model_of:  # opened again (the server lost track): drop the old copy
                _release(key, fields, models, users, model_of, checked)
            kw["model"] = models.setdefault(model_id, kw["model"])
            users[model_id] = users.get(model_id, 0) + 1
            model_of[key] = model_id
            fields[key] = kw
        elif op == "drop":
            _release(msg[1], fields, models, users, model_of, checked)
        elif op == "solve":
            _, key, tick = msg
            reply: tuple[Any, ...]
            try:
                if key not in fields:
                    raise SolverError(f"the solver process has no session {key!r}")
                reply = ("ok", *timed_solve(fields[key], tick,
                                            constants_checked=key in checked))
                checked.add(key)
            except KoopnavError as exc:
                reply = ("err", exc)
            try:
                data = _frame(reply)
            except Exception as exc:  # an exception that does not pickle: say what it was
                data = _frame(("err", SolverError(f"the solver failed: {type(exc).__name__}")))
            sock.sendall(data)


def _release(key: str, fields: dict[str, dict[str, Any]], models: dict[str, Any],
             users: dict[str, int], model_of: dict[str, str], checked: set[str]) -> None:
    """Forget session ``key``: its fields, its validation mark, its hold on its model (a
    model no session holds is dropped). ``checked`` only ever holds keys of ``fields``."""
    fields.pop(key, None)
    checked.discard(key)
    model_id = model_of.pop(key, None)
    if model_id is not None:
        users[model_id] -= 1
        if users[model_id] <= 0:
            del users[model_id]
            models.pop(model_id, None)


def _child_main(argv: list[str]) -> None:
    fd, parent = int(argv[0]), int(argv[1])
    die_with_parent(parent)
    # Ctrl-C in the server's terminal reaches the whole process group: the server shuts down
    # gracefully and closes our socket, which ends us; no traceback of our own meanwhile
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sock = socket.socket(fileno=fd)
    with contextlib.suppress(OSError):
        serve(sock)


# ---------------------------------------------------------------------------- the server


@dataclass
class _Slot:
    index: int
    proc: subprocess.Popen[bytes] | None = None
    sock: socket.socket | None = None
    ready: bool = False
    started: float = 0.0
    deaths: int = 0  # quick deaths in a row (back-off)
    opened: set[str] = field(default_factory=set)
    pending: deque[asyncio.Future[Any]] = field(default_factory=deque)
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    writing: bool = False
    restart: asyncio.TimerHandle | None = None


class SolvePool:
    """``workers`` child processes that run sessions' solves (module doc).

    Created and used on one event loop: :meth:`start` (inside the loop: the app's lifespan),
    :meth:`solve` (from coroutines on it), :meth:`close`; :meth:`forget` may be called from
    any thread. Children are started from the loop's thread only, because ``PR_SET_PDEATHSIG``
    fires when the *thread* that started a child exits.
    """

    def __init__(self, workers: int, *, reply_timeout_s: float = 5.0, max_pending: int = 32,
                 python: str = sys.executable) -> None:
        if workers < 1:
            raise ValueError("a solve pool needs at least one worker")
        self.workers = workers
        self.reply_timeout_s = reply_timeout_s
        self.max_pending = max_pending
        self.python = python
        self._slots = [_Slot(i) for i in range(workers)]
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closed = False

    # ------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Start the children (from a coroutine on the loop that will use the pool); solves
        run in the server until each child has said it is ready."""
        self._loop = asyncio.get_running_loop()
        for slot in self._slots:
            self._spawn(slot)

    @property
    def ready(self) -> int:
        """How many children are up and answering."""
        return sum(s.ready for s in self._slots)

    def pids(self) -> list[int]:
        return [s.proc.pid for s in self._slots if s.proc is not None]

    def close(self) -> None:
        """Close every child's socket (each exits at EOF), fail what is pending, reap them."""
        self._closed = True
        procs = []
        for slot in self._slots:
            if slot.restart is not None:
                slot.restart.cancel()
            proc = slot.proc
            self._drop_slot(slot, SolverError("the server is shutting down"))
            if proc is not None:
                procs.append(proc)
        deadline = time.monotonic() + 2.0
        for proc in procs:
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def _spawn(self, slot: _Slot) -> None:
        slot.restart = None
        if self._closed:
            return
        assert self._loop is not None
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        env = dict(os.environ)
        # the child imports this very package, wherever the server found it
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            env.setdefault(var, "1")  # one solve at a time per child: BLAS threads only contend
        try:
            slot.proc = subprocess.Popen(
                [self.python, "-m", "service.solve_pool", str(theirs.fileno()), str(os.getpid())],
                pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, env=env)
        except OSError as exc:
            log.error("could not start a solver process: %s", exc)
            ours.close()
            theirs.close()
            self._schedule_restart(slot)
            return
        finally:
            with contextlib.suppress(OSError):
                theirs.close()
        ours.setblocking(False)
        slot.sock = ours
        slot.started = time.monotonic()
        self._loop.add_reader(ours.fileno(), self._readable, slot)

    def _schedule_restart(self, slot: _Slot) -> None:
        if self._closed or self._loop is None:
            return
        quick = time.monotonic() - slot.started < _FAST_DEATH_S
        slot.deaths = slot.deaths + 1 if quick else 0
        delay = 0.0 if slot.deaths <= 1 else min(_MAX_BACKOFF_S, 2.0 ** (slot.deaths - 1))
        slot.restart = self._loop.call_later(delay, self._spawn, slot)

    def _drop_slot(self, slot: _Slot, error: KoopnavError) -> None:
        """Forget the child of ``slot``: its socket closed, it killed, its solves failed."""
        if slot.sock is not None:
            if self._loop is not None:
                with contextlib.suppress(Exception):
                    self._loop.remove_reader(slot.sock.fileno())
                    self._loop.remove_writer(slot.sock.fileno())
            slot.sock.close()
            slot.sock = None
        slot.ready = False
        slot.writing = False
        slot.opened.clear()
        slot.inbuf.clear()
        slot.outbuf.clear()
        while slot.pending:
            fut = slot.pending.popleft()
            if not fut.done():
                fut.set_exception(error)

    def _fail(self, slot: _Slot, why: str) -> None:
        proc = slot.proc
        if proc is not None and proc.poll() is None:
            proc.kill()
        code = None if proc is None else proc.poll()
        log.warning("solver process %d (pid %s) %s (exit code %s); starting another",
                    slot.index, None if proc is None else proc.pid, why, code)
        self._drop_slot(slot, SolverError(f"the solver process {why}; retry the step"))
        if proc is not None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=1.0)
        slot.proc = None
        self._schedule_restart(slot)

    # ------------------------------------------------------------ I/O (loop thread)

    def _send(self, slot: _Slot, msg: Any) -> None:
        slot.outbuf += _frame(msg)
        if not slot.writing:
            self._writable(slot)

    def _writable(self, slot: _Slot) -> None:
        assert self._loop is not None
        if slot.sock is None:
            return
        try:
            while slot.outbuf:
                sent = slot.sock.send(slot.outbuf)
                del slot.outbuf[:sent]
        except BlockingIOError:
            pass
        except OSError:
            self._fail(slot, "closed its socket")
            return
        if slot.outbuf and not slot.writing:
            slot.writing = True
            self._loop.add_writer(slot.sock.fileno(), self._writable, slot)
        elif not slot.outbuf and slot.writing:
            slot.writing = False
            self._loop.remove_writer(slot.sock.fileno())

    def _readable(self, slot: _Slot) -> None:
        if slot.sock is None:
            return
        try:
            while True:
                chunk = slot.sock.recv(1 << 16)
                if not chunk:
                    self._fail(slot, "exited")
                    return
                slot.inbuf += chunk
                if len(chunk) < 1 << 16:
                    break
        except BlockingIOError:
            pass
        except ConnectionError:  # reset: it died with unread data in its socket
            self._fail(slot, "exited")
            return
        except OSError:
            self._fail(slot, "closed its socket")
            return
        while len(slot.inbuf) >= _HEADER.size:
            (n,) = _HEADER.unpack_from(slot.inbuf)
            if n > MAX_FRAME_BYTES:
                self._fail(slot, f"sent a {n}-byte message")
                return
            if len(slot.inbuf) < _HEADER.size + n:
                break
            body = bytes(slot.inbuf[_HEADER.size:_HEADER.size + n])
            del slot.inbuf[:_HEADER.size + n]
            try:
                msg = pickle.loads(body)
                self._handle(slot, msg)
            except Exception as exc:
                self._fail(slot, f"sent an unreadable answer ({type(exc).__name__})")
                return

    def _handle(self, slot: _Slot, msg: tuple[Any, ...]) -> None:
        if msg[0] == "ready":
            slot.ready = True
            return
        if not slot.pending:
            raise ValueError("an answer nobody asked for")
        fut = slot.pending.popleft()
        if fut.done():  # its caller timed out and has gone
            return
        if msg[0] == "ok":
            fut.set_result((msg[1], float(msg[2])))
        elif msg[0] == "err" and isinstance(msg[1], KoopnavError):
            fut.set_exception(msg[1])
        else:
            raise ValueError(f"unknown answer {msg[0]!r}")

    # ------------------------------------------------------------ API

    def _slot_of(self, key: str) -> _Slot:
        return self._slots[zlib.crc32(key.encode()) % self.workers]

    async def solve(self, key: str, fields: Callable[[], tuple[str, dict[str, Any]]],
                    tick: dict[str, Any]) -> tuple[Any, float] | None:
        """The :class:`MPCResult` of session ``key``'s tick and the child's solve time (s),
        or None when the session's child is not ready or has ``max_pending`` solves waiting
        (the caller then solves in process). ``fields()`` gives (model id, the constant request
        fields); called only when the child does not hold them yet. Raises what the solve
        raises (a :class:`KoopnavError`), and :class:`SolverError` when the child dies or does
        not answer within ``reply_timeout_s`` (it is then replaced)."""
        slot = self._slot_of(key)
        if self._closed or not slot.ready or len(slot.pending) >= self.max_pending:
            return None
        assert self._loop is not None
        if key not in slot.opened:
            model_id, kw = fields()
            self._send(slot, ("open", key, model_id, kw))
            if slot.sock is None:  # the child went away as we wrote: solve in the server
                return None
            slot.opened.add(key)
        fut: asyncio.Future[Any] = self._loop.create_future()
        slot.pending.append(fut)
        self._send(slot, ("solve", key, tick))
        sock = slot.sock
        try:
            answer: tuple[Any, float] = await asyncio.wait_for(fut, self.reply_timeout_s)
        except TimeoutError:
            if slot.sock is sock and sock is not None:  # the same child still: it is stuck
                self._fail(slot, f"did not answer in {self.reply_timeout_s:g} s")
            raise SolverError(f"the solver process did not answer in "
                              f"{self.reply_timeout_s:g} s; retry the step") from None
        return answer

    def forget(self, key: str) -> None:
        """Tell the session's child to drop what it holds for ``key`` (any thread)."""
        loop = self._loop
        if loop is None or self._closed:
            return
        with contextlib.suppress(RuntimeError):  # the loop has closed: so has the pool
            loop.call_soon_threadsafe(self._forget, key)

    def _forget(self, key: str) -> None:
        slot = self._slot_of(key)
        if key in slot.opened and slot.sock is not None:
            slot.opened.discard(key)
            self._send(slot, ("drop", key))


if __name__ == "__main__":
    _child_main(sys.argv[1:])
