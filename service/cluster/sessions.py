"""MPC sessions in Redis: any replica steps any session, a replica can die mid-episode.

Keys (prefix ``KOOPNAV_REDIS_PREFIX``, default ``koopnav``):

* ``<p>:ses:<id>:cfg``: the session's :class:`~service.sessions.SessionConfig` (obstacles,
  footprint, path, solver...), written once at creation; immutable, so every replica decodes it
  once and keeps it (``session_config_cache``), and loads the model it names into its own model
  cache;
* ``<p>:ses:<id>``: a hash ``{v: version, doc: the Session's other fields}`` (waypoints,
  progress, warm start, last command, steps, goal_reached: :mod:`service.cluster.codec`, every
  field, none listed here);
* ``<p>:sessions``: a sorted set id -> expiry (ms), for the session cap and ``Retry-After``.

Both keys of a session expire together (Redis TTL = ``session_idle_s``), refreshed by every
read and step: an idle session disappears from Redis by itself, with no sweeper.

**Per-session ordering by compare-and-set.** A step reads the hash (its version ``v``), runs
the controller (:meth:`SessionManager.advance`, the same code as a single machine), and writes
the new state with a Lua script that applies only if ``v`` is still the stored version, and
bumps it. Two replicas stepping one session at once: one write wins, the other finds a newer
version, re-reads and recomputes from the winner's state (at most ``CAS_ATTEMPTS`` times, then
409). So the warm start and last command always follow the order in which answers were given,
and no state is ever half-written. Compare-and-set, not a lock: a replica that dies mid-step
holds nothing, so the robot's next step (on another replica) goes ahead at once instead of
waiting for a lock to expire; the price is a wasted solve when two steps of one session race,
which a single robot stepping at 10 Hz does not do.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from service.arrays import FloatArray
from service.cluster import codec
from service.cluster.redis_conn import unavailable
from service.errors import Conflict, CorruptData, LimitExceeded, NotFound
from service.koopman.models import DynamicsModel
from service.sessions import (
    Session,
    SessionConfig,
    SessionManager,
    StepResult,
    check_solver,
    new_session_id,
)

if TYPE_CHECKING:
    from redis import Redis

__all__ = ["CAS_ATTEMPTS", "RedisSessions"]

#: a step that keeps losing the compare-and-set gives up (409) after this many solves
CAS_ATTEMPTS = 4

# KEYS: state, config, index. ARGV: expected version, new doc, ttl ms, now ms, id.
# 1 = written, 0 = another write came first, -1 = no such session (expired or deleted).
_CAS = """
local v = redis.call('HGET', KEYS[1], 'v')
if not v then return -1 end
if v ~= ARGV[1] then return 0 end
redis.call('HSET', KEYS[1], 'v', tostring(tonumber(v) + 1), 'doc', ARGV[2])
redis.call('PEXPIRE', KEYS[1], ARGV[3])
redis.call('PEXPIRE', KEYS[2], ARGV[3])
redis.call('ZADD', KEYS[3], tonumber(ARGV[4]) + tonumber(ARGV[3]), ARGV[5])
return 1
"""
# KEYS: state, config, index. ARGV: ttl ms, now ms, id. Returns {v, doc} (refreshing the TTL)
# or nil.
_READ = """
local r = redis.call('HMGET', KEYS[1], 'v', 'doc')
if not r[1] then return nil end
redis.call('PEXPIRE', KEYS[1], ARGV[1])
redis.call('PEXPIRE', KEYS[2], ARGV[1])
redis.call('ZADD', KEYS[3], tonumber(ARGV[2]) + tonumber(ARGV[1]), ARGV[3])
return r
"""
# KEYS: index. ARGV: now ms. Drops expired ids; returns {count, soonest expiry ms or -1}.
_COUNT = """
redis.call('ZREMRANGEBYSCORE', KEYS[1], '-inf', ARGV[1])
local first = redis.call('ZRANGE', KEYS[1], 0, 0, 'WITHSCORES')
return {redis.call('ZCARD', KEYS[1]), first[2] or '-1'}
"""
# KEYS: state, config, index. ARGV: cap, config doc, state doc, ttl ms, now ms, id.
# 1 = created, 0 = the cap is reached.
_CREATE = """
redis.call('ZREMRANGEBYSCORE', KEYS[3], '-inf', ARGV[5])
if redis.call('ZCARD', KEYS[3]) >= tonumber(ARGV[1]) then return 0 end
redis.call('SET', KEYS[2], ARGV[2], 'PX', ARGV[4])
redis.call('HSET', KEYS[1], 'v', '1', 'doc', ARGV[3])
redis.call('PEXPIRE', KEYS[1], ARGV[4])
redis.call('ZADD', KEYS[3], tonumber(ARGV[5]) + tonumber(ARGV[4]), ARGV[6])
return 1
"""


class RedisSessions(SessionManager):
    """The :class:`SessionManager` interface over Redis (module doc); ``model(model_id)``
    loads a model (the replica's model cache)."""

    def __init__(
        self,
        redis: Redis,
        model: Callable[[str], DynamicsModel],
        max_sessions: int,
        idle_s: float,
        *,
        prefix: str = "koopnav",
        config_cache: int = 4096,
        max_grid_cells: int = 1_000_000,
        max_plan_work: float = 5e7,
    ) -> None:
        super().__init__(max_sessions, idle_s, max_grid_cells=max_grid_cells,
                         max_plan_work=max_plan_work, clock=time.time)
        self.redis = redis
        self._model = model
        self._prefix = prefix
        self._ttl_ms = max(1, math.ceil(idle_s * 1000))
        self._configs: OrderedDict[str, SessionConfig] = OrderedDict()
        self._config_cache = config_cache
        self._cache_lock = threading.Lock()
        self._cas = redis.register_script(_CAS)
        self._read = redis.register_script(_READ)
        self._count = redis.register_script(_COUNT)
        self._create = redis.register_script(_CREATE)

    # ------------------------------------------------------------ keys and codec

    def _keys(self, sid: str) -> list[str]:
        return [f"{self._prefix}:ses:{sid}", f"{self._prefix}:ses:{sid}:cfg",
                f"{self._prefix}:sessions"]

    def _extra(self, cls: type[Any], fields: dict[str, Any]) -> dict[str, Any]:
        if cls is SessionConfig:
            return {"model": self._model(str(fields["model_id"]))}
        return {}

    def _config(self, sid: str) -> SessionConfig:
        with self._cache_lock:
            cfg = self._configs.get(sid)
            if cfg is not None:
                self._configs.move_to_end(sid)
                return cfg
        with unavailable("reading the session"):
            raw = self.redis.get(self._keys(sid)[1])
        if raw is None:
            raise self._not_found(sid)
        cfg = self._decode(sid, raw)
        assert isinstance(cfg, SessionConfig)
        with self._cache_lock:
            self._configs[sid] = cfg
            while len(self._configs) > self._config_cache:
                self._configs.popitem(last=False)
        return cfg

    def _decode(self, sid: str, raw: bytes | str, config: SessionConfig | None = None
                ) -> Any:
        def extra(cls: type[Any], fields: dict[str, Any]) -> dict[str, Any]:
            if cls is Session:
                return {"config": config}
            return self._extra(cls, fields)

        try:
            return codec.loads(raw, extra)
        except codec.CodecError as exc:
            raise CorruptData(f"session {sid} is corrupt in the shared state: {exc}",
                              field="id") from None

    @staticmethod
    def _not_found(sid: str) -> NotFound:
        return NotFound(f"no session with id {str(sid)[:80]!r} (it may have expired)",
                        field="id")

    def _now_ms(self) -> int:
        return int(self._clock() * 1000)

    # ------------------------------------------------------------ table

    def __len__(self) -> int:
        with unavailable("counting sessions"):
            count, _ = self._count(keys=[self._keys("")[2]], args=[self._now_ms()])
        return int(count)

    def create(self, config: SessionConfig, start: tuple[float, float] | None = None) -> Session:
        check_solver(config)
        self._check_room()
        route = self.initial_route(config, start)  # planning: no Redis round trip held open
        now = self._clock()
        session = Session(new_session_id(), config, created=now, last_access=now, **route)
        with unavailable("creating the session"):
            made = self._create(keys=self._keys(session.id), args=[
                self.max_sessions, codec.dumps(config), codec.dumps(session), self._ttl_ms,
                self._now_ms(), session.id])
        if not made:
            self._check_room()
            raise self._full(self.max_sessions, now)  # filled up while we planned
        with self._cache_lock:
            self._configs[session.id] = config
        return session

    def _check_room(self) -> None:
        with unavailable("counting sessions"):
            count, soonest = self._count(keys=[self._keys("")[2]], args=[self._now_ms()])
        if int(count) >= self.max_sessions:
            raise self._full(int(count), float(soonest) / 1000.0)

    def _full(self, count: int, soonest_expiry: float) -> LimitExceeded:
        wait = max(1, math.ceil(soonest_expiry - self._clock()))
        return LimitExceeded(
            f"{count} sessions are open (the cap is {self.max_sessions}); delete one or retry "
            "after an idle one expires", retry_after=wait)

    def _load(self, sid: str) -> tuple[Session, str]:
        """The session and its version, refreshing its expiry."""
        if not sid.startswith("ses_") or len(sid) > 64:
            raise self._not_found(sid)
        with unavailable("reading the session"):
            got = self._read(keys=self._keys(sid), args=[self._ttl_ms, self._now_ms(), sid])
        if got is None:
            raise self._not_found(sid)
        version, doc = got
        session = self._decode(sid, doc, self._config(sid))
        assert isinstance(session, Session)
        return session, version.decode() if isinstance(version, bytes) else str(version)

    def try_step_now(self, session_id: str, state: FloatArray) -> StepResult | None:
        """Never: a step here waits on Redis round trips, so it runs in a worker thread."""
        return None

    def get(self, session_id: str) -> Session:
        return self._load(session_id)[0]

    def delete(self, session_id: str) -> None:
        keys = self._keys(session_id)
        with unavailable("deleting the session"):
            pipe = self.redis.pipeline()
            pipe.delete(keys[0], keys[1])
            pipe.zrem(keys[2], session_id)
            removed, _ = pipe.execute()
        with self._cache_lock:
            self._configs.pop(session_id, None)
        if not removed:
            raise NotFound(f"no session with id {str(session_id)[:80]!r}", field="id")

    # ------------------------------------------------------------ control

    def step(self, session_id: str, state: FloatArray) -> StepResult:
        """One tick: read, :meth:`advance`, compare-and-set (module doc)."""
        for _ in range(CAS_ATTEMPTS):
            session, version = self._load(session_id)
            result = self.advance(session, state)
            with unavailable("saving the session"):
                written = self._cas(keys=self._keys(session_id), args=[
                    version, codec.dumps(session), self._ttl_ms, self._now_ms(), session_id])
            if written == 1:
                return result
            if written == -1:
                raise self._not_found(session_id)  # deleted or expired while we solved
        raise Conflict(f"session {session_id} is being stepped by other requests at the same "
                       "time; step one session from one control loop", field="id")
