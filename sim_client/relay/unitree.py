"""Unitree built-in locomotion ("loco"/sport service) over DDS, with cyclonedds 11.

The IDL types are declared here with ``cyclonedds.idl`` dataclasses because the official
``unitree_sdk2py`` pins cyclonedds 0.10.2 (no wheel for Python 3.11). They are tested to have
the same XTypes type identifiers as the vendor's own generated classes (``unitree-sdk2`` 1.0.1
on cyclonedds 0.10.2, tests/sim_client/relay/test_unitree_conformance.py), which is what
endpoint matching compares. Two traps on the way there: the IDL's ``octet`` is ``types.byte``
in cyclonedds 11 (``types.uint8`` meant the octet in 0.10 but is TK_UINT8 in 11: the vendor's
generated files say ``uint8`` and mean ``byte``), and every member must be declared in order,
down to ``SportModeState_.path_point`` that the relay never reads: a struct with fewer members
is a different type and simply never matches.

RPC: requests on ``rt/api/<service>/request``, answers on ``rt/api/<service>/response`` (the
service is ``sport`` from ai_sport 8.2 on, ``loco`` before: ``--service-name``); the header's
``identity.id`` is a per-request id, ``identity.api_id`` the API: 7105 SetVelocity
(``{"velocity": [vx, vy, omega], "duration": d}``), 7101 SetFsmId (``{"data": id}``), 7001
GetFsmId (answer ``{"data": id}``). Odometry: ``rt/odommodestate`` (``SportModeState_``).
"""

# No ``from __future__ import annotations``: cyclonedds resolves the IDL field types from the
# real annotation objects and cannot resolve builtins (``str``) given as strings.
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import annotations as annotate
from cyclonedds.idl import types
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from sim_client.relay.base import BackendFailed, RelayError

if TYPE_CHECKING:
    # mypy reads cyclonedds as untyped (its IDL field annotations are a runtime DSL, see
    # pyproject); this says what the real base class takes: a ``typename`` class keyword.
    class IdlStruct:
        def __init_subclass__(cls, typename: str = "", **kwargs: Any) -> None: ...
else:
    from cyclonedds.idl import IdlStruct

#: the RPC service of the G1's built-in locomotion: ``sport`` from ai_sport 8.2 on (what
#: unitree_sdk2_python's ``g1/loco`` client names it), ``loco`` on older firmware
DEFAULT_SERVICE = "sport"
ODOM_TOPIC = "rt/odommodestate"
API_GET_FSM_ID = 7001
API_SET_FSM_ID = 7101
API_SET_VELOCITY = 7105
#: apis that change nothing on the robot: :meth:`UnitreeLoco.call` may ask them again
READ_ONLY_APIS = frozenset({API_GET_FSM_ID})
#: how long :meth:`UnitreeLoco.call` waits for an answer to a read-only query before asking again
REASK_S = 0.5
#: the SDK's ``LocoClient.Start()`` (SetFsmId 500)
FSM_START = 500
#: FSM ids in which the G1 walks on SetVelocity (500 walk, 501 walk/run, 801 run: the ids
#: unitree_sdk2's G1 headers list as the locomotion states); velocities are refused elsewhere
WALKING_FSM_IDS = (500, 501, 801)
#: what the error codes of an answer mean (unitree_sdk2py ``rpc/internal.py``; 7302 from the
#: G1 loco service), for the incident messages
ERROR_CODES = {3001: "unknown error", 3102: "client send failed", 3104: "client api timeout",
               3201: "server send failed", 3202: "server internal error",
               3203: "api not implemented by this service (firmware/service name?)",
               3204: "bad api parameter", 3205: "lease denied (another client holds it)",
               7302: "invalid fsm id"}


def request_topic(service: str) -> str:
    """``rt/api/<service>/request`` (the SDK's ``GetClientChannelName``)."""
    return f"rt/api/{service}/request"


def response_topic(service: str) -> str:
    return f"rt/api/{service}/response"


def describe(code: int) -> str:
    """``7302 (invalid fsm id)``."""
    return f"{code} ({ERROR_CODES.get(code, 'unknown code')})"


log = logging.getLogger("koopnav.relay")


# --- unitree_api::msg::dds_ -------------------------------------------------------------------

@dataclass
@annotate.final
@annotate.autoid("sequential")
class RequestIdentity_(IdlStruct, typename="unitree_api.msg.dds_.RequestIdentity_"):
    id: types.int64 = 0
    api_id: types.int64 = 0


@dataclass
@annotate.final
@annotate.autoid("sequential")
class RequestLease_(IdlStruct, typename="unitree_api.msg.dds_.RequestLease_"):
    id: types.int64 = 0


@dataclass
@annotate.final
@annotate.autoid("sequential")
class RequestPolicy_(IdlStruct, typename="unitree_api.msg.dds_.RequestPolicy_"):
    priority: types.int32 = 0
    noreply: bool = False


@dataclass
@annotate.final
@annotate.autoid("sequential")
class RequestHeader_(IdlStruct, typename="unitree_api.msg.dds_.RequestHeader_"):
    identity: RequestIdentity_ = field(default_factory=RequestIdentity_)
    lease: RequestLease_ = field(default_factory=RequestLease_)
    policy: RequestPolicy_ = field(default_factory=RequestPolicy_)


@dataclass
@annotate.final
@annotate.autoid("sequential")
class Request_(IdlStruct, typename="unitree_api.msg.dds_.Request_"):
    header: RequestHeader_ = field(default_factory=RequestHeader_)
    parameter: str = ""
    binary: types.sequence[types.byte] = field(default_factory=list)


@dataclass
@annotate.final
@annotate.autoid("sequential")
class ResponseStatus_(IdlStruct, typename="unitree_api.msg.dds_.ResponseStatus_"):
    code: types.int32 = 0


@dataclass
@annotate.final
@annotate.autoid("sequential")
class ResponseHeader_(IdlStruct, typename="unitree_api.msg.dds_.ResponseHeader_"):
    identity: RequestIdentity_ = field(default_factory=RequestIdentity_)
    status: ResponseStatus_ = field(default_factory=ResponseStatus_)


@dataclass
@annotate.final
@annotate.autoid("sequential")
class Response_(IdlStruct, typename="unitree_api.msg.dds_.Response_"):
    header: ResponseHeader_ = field(default_factory=ResponseHeader_)
    data: str = ""
    binary: types.sequence[types.byte] = field(default_factory=list)


# --- unitree_go::msg::dds_ --------------------------------------------------------------------

@dataclass
@annotate.final
@annotate.autoid("sequential")
class TimeSpec_(IdlStruct, typename="unitree_go.msg.dds_.TimeSpec_"):
    sec: types.int32 = 0
    nanosec: types.uint32 = 0


@dataclass
@annotate.final
@annotate.autoid("sequential")
class IMUState_(IdlStruct, typename="unitree_go.msg.dds_.IMUState_"):
    quaternion: types.array[types.float32, 4] = field(default_factory=lambda: [0.0] * 4)
    gyroscope: types.array[types.float32, 3] = field(default_factory=lambda: [0.0] * 3)
    accelerometer: types.array[types.float32, 3] = field(default_factory=lambda: [0.0] * 3)
    rpy: types.array[types.float32, 3] = field(default_factory=lambda: [0.0] * 3)
    temperature: types.byte = 0


@dataclass
@annotate.final
@annotate.autoid("sequential")
class PathPoint_(IdlStruct, typename="unitree_go.msg.dds_.PathPoint_"):
    t_from_start: types.float32 = 0.0
    x: types.float32 = 0.0
    y: types.float32 = 0.0
    yaw: types.float32 = 0.0
    vx: types.float32 = 0.0
    vy: types.float32 = 0.0
    vyaw: types.float32 = 0.0


@dataclass
@annotate.final
@annotate.autoid("sequential")
class SportModeState_(IdlStruct, typename="unitree_go.msg.dds_.SportModeState_"):
    """Used: ``position`` (world x, y, z), ``velocity`` (world frame), ``imu_state.rpy``
    (yaw = rpy[2]) and ``yaw_speed``; the rest only to match the type."""

    stamp: TimeSpec_ = field(default_factory=TimeSpec_)
    error_code: types.uint32 = 0
    imu_state: IMUState_ = field(default_factory=IMUState_)
    mode: types.byte = 0
    progress: types.float32 = 0.0
    gait_type: types.byte = 0
    foot_raise_height: types.float32 = 0.0
    position: types.array[types.float32, 3] = field(default_factory=lambda: [0.0] * 3)
    body_height: types.float32 = 0.0
    velocity: types.array[types.float32, 3] = field(default_factory=lambda: [0.0] * 3)
    yaw_speed: types.float32 = 0.0
    range_obstacle: types.array[types.float32, 4] = field(default_factory=lambda: [0.0] * 4)
    foot_force: types.array[types.int16, 4] = field(default_factory=lambda: [0] * 4)
    foot_position_body: types.array[types.float32, 12] = field(default_factory=lambda: [0.0] * 12)
    foot_speed_body: types.array[types.float32, 12] = field(default_factory=lambda: [0.0] * 12)
    path_point: types.array[PathPoint_, 10] = field(
        default_factory=lambda: [PathPoint_() for _ in range(10)])


# --- domain -----------------------------------------------------------------------------------

def dds_config(interface: str | None = None, peers: list[str] | None = None) -> str:
    """A Cyclone DDS XML configuration restricted to one network interface.

    ``peers`` switches multicast off and discovers only those unicast addresses (the tests use
    ``interface="lo", peers=["127.0.0.1"]``: loopback often has no MULTICAST flag).
    """
    parts = ["<CycloneDDS><Domain Id=\"any\"><General>"]
    if interface:
        parts.append(f"<Interfaces><NetworkInterface name=\"{interface}\"/></Interfaces>")
    if peers:
        parts.append("<AllowMulticast>false</AllowMulticast></General><Discovery><Peers>")
        parts += [f"<Peer address=\"{p}\"/>" for p in peers]
        parts.append("</Peers><ParticipantIndex>auto</ParticipantIndex>"
                     "<MaxAutoParticipantIndex>30</MaxAutoParticipantIndex></Discovery>")
    else:
        parts.append("</General>")
    parts.append("</Domain></CycloneDDS>")
    return "".join(parts)


class DdsDomain:
    """One participant on ``domain_id`` with an explicit configuration (kept alive together)."""

    def __init__(self, domain_id: int, config: str | None = None) -> None:
        # A Domain object must exist before the participant for the configuration to apply.
        self.domain = Domain(domain_id, config) if config else None
        self.participant = DomainParticipant(domain_id)
        self._topics: dict[str, Topic] = {}

    def topic(self, name: str, data_type: type) -> Topic:
        if name not in self._topics:
            self._topics[name] = Topic(self.participant, name, data_type)
        return self._topics[name]


# --- the backend ------------------------------------------------------------------------------

class UnitreeLoco:
    """:class:`~sim_client.relay.base.Backend` over the loco RPC.

    ``send`` publishes SetVelocity without waiting for the answer (a blocking call per tick
    would cost the loop a round trip); a reader thread takes the answers. Acting on them:

    * an answer to SetVelocity with a non-zero code is an incident (``report``), and the robot
      is told to stop at once; after ``max_errors`` such answers in a row the backend has
      *failed*: the next ``send`` raises :class:`~sim_client.relay.base.BackendFailed` (the
      relay stops the robot and ends the episode as ``robot_error``);
    * velocities are sent only while the FSM is a walking mode (``walking``): the relay checks
      it before the first command (:meth:`require_walking`), and ``send`` asks again every
      ``fsm_period_s`` without waiting; an answer outside ``walking`` fails the backend too.

    :meth:`call` waits for one answer (FSM queries at start-up).
    """

    def __init__(self, domain: DdsDomain, service: str = DEFAULT_SERVICE, max_errors: int = 3,
                 walking: tuple[int, ...] | None = None, fsm_period_s: float = 1.0,
                 report: Callable[[str, str, str], None] | None = None) -> None:
        self.domain = domain
        self.service = service
        self.max_errors = max_errors
        self.walking = walking or WALKING_FSM_IDS
        self.fsm_period_s = fsm_period_s
        #: ``report(kind, message, action)``: the relay sets it to the watchdog's incident log
        self.report = report or (lambda kind, msg, action: log.warning("%s: %s -> %s", kind,
                                                                       msg, action))
        self.writer = DataWriter(domain.participant,
                                 domain.topic(request_topic(service), Request_))
        self.reader = DataReader(domain.participant,
                                 domain.topic(response_topic(service), Response_))
        self._next_id = int(time.time() * 1e6)  # unique across restarts, like the SDK's ids
        self._lock = threading.Lock()
        self._answers: dict[int, Response_] = {}
        self._pending: set[int] = set()
        self._fsm_queries: set[int] = set()
        self._stops: set[int] = set()  # ids of our stop requests (an error there: no re-stop)
        self._fsm_asked = -math.inf
        self.requests: dict[int, int] = {}  # api id -> requests sent
        self.responses = 0
        self.errors: list[tuple[int, int]] = []  # (api id, code) of every error answer
        self._in_a_row = 0
        self.fsm: int | None = None
        self.failure: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="loco-responses", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            for r in self.reader.take(32):
                if isinstance(r, Response_):
                    self._answer(r)
            self._stop.wait(0.005)

    def _answer(self, r: Response_) -> None:
        rid, api, code = r.header.identity.id, r.header.identity.api_id, r.header.status.code
        stop = False
        with self._lock:
            self.responses += 1
            if rid in self._pending:
                self._answers[rid] = r
            if rid in self._fsm_queries:
                self._fsm_queries.discard(rid)
                self._fsm_answer(r)
            if api != API_SET_VELOCITY:
                return
            if code == 0:
                self._in_a_row = 0
                self._stops.discard(rid)
                return
            self.errors.append((api, code))
            self._in_a_row += 1
            # a failed stop is not answered by another stop (that would loop at the round-trip
            # rate); the robot's own duration and the watchdog's repeats still apply
            stop = rid not in self._stops
            self._stops.discard(rid)
            if self._in_a_row >= self.max_errors and self.failure is None:
                self.failure = (f"{self._in_a_row} SetVelocity answers in a row with an error "
                                f"code, the last {describe(code)}")
        if stop:
            self.report("robot_error", f"SetVelocity answered {describe(code)}", "stop")
            self.stop()

    def _fsm_answer(self, r: Response_) -> None:
        """A periodic FSM query answered (under the lock)."""
        if r.header.status.code != 0:
            return  # the query failed: the next one decides
        try:
            self.fsm = int(json.loads(r.data).get("data"))
        except (ValueError, TypeError, AttributeError):
            return
        if self.fsm not in self.walking and self.failure is None:
            self.failure = (f"the FSM id is now {self.fsm}, not a walking mode "
                            f"{list(self.walking)}")

    def request(self, api_id: int, parameter: dict[str, Any] | None = None,
                wait: bool = False, track: set[int] | None = None) -> int:
        """Write one request; its id. ``wait``: keep the answer for :meth:`call`; ``track``:
        a set the id joins before the write (so no answer can come first)."""
        with self._lock:
            self._next_id += 1
            rid = self._next_id
            if wait:
                self._pending.add(rid)
            if track is not None:
                if len(track) > 1000:  # unanswered ones (robot gone): keep it bounded
                    track.clear()
                track.add(rid)
            self.requests[api_id] = self.requests.get(api_id, 0) + 1
        req = Request_(header=RequestHeader_(identity=RequestIdentity_(id=rid, api_id=api_id)),
                       parameter=json.dumps(parameter) if parameter is not None else "")
        self.writer.write(req)
        return rid

    def matched(self) -> bool:
        """Whether discovery has paired our request writer with the service's reader and our
        response reader with its writer. A request written before that is lost (volatile
        durability: nobody to deliver it to), so :meth:`call` waits for it first."""
        return bool(self.writer.get_matched_subscriptions()
                    and self.reader.get_matched_publications())

    def call(self, api_id: int, parameter: dict[str, Any] | None = None,
             timeout: float = 2.0) -> dict[str, Any]:
        """Send one request and wait for its answer; the answer's JSON ``data`` (or ``{}``).

        Like the SDK's ``ClientStub`` (``ChannelPublisher.Write(sample, timeout)`` waits for a
        matched subscriber, then ``future.GetResult(timeout)`` for the answer), up to
        ``timeout`` goes to discovery and another ``timeout`` to the answer. A read-only query
        (GetFsmId) is asked again every :data:`REASK_S` while unanswered: discovery can pair
        our side before the service's side (its response writer may not know our reader yet),
        and its answer to the first ask is then lost; a command (SetFsmId) is sent once.
        """
        start = time.monotonic()
        while not self.matched() and time.monotonic() - start < timeout:
            time.sleep(0.01)
        rids = [self.request(api_id, parameter, wait=True)]
        asked = time.monotonic()
        deadline = asked + timeout
        try:
            while time.monotonic() < deadline:
                with self._lock:
                    r = next((self._answers.pop(i) for i in rids if i in self._answers), None)
                if r is not None:
                    if r.header.status.code != 0:
                        raise RelayError(f"{self.service} api {api_id} answered code "
                                         f"{describe(r.header.status.code)}")
                    return json.loads(r.data) if r.data else {}
                if api_id in READ_ONLY_APIS and time.monotonic() - asked >= REASK_S:
                    rids.append(self.request(api_id, parameter, wait=True))
                    asked = time.monotonic()
                time.sleep(0.005)
        finally:
            with self._lock:
                for rid in rids:
                    self._pending.discard(rid)
                    self._answers.pop(rid, None)
        other = "loco" if self.service == "sport" else "sport"
        raise RelayError(
            f"no answer from the {self.service!r} service to api {api_id} in "
            f"{time.monotonic() - start:.1f} s (is the robot on this DDS domain/interface and "
            "in its built-in locomotion? The G1's service is 'sport' from ai_sport 8.2 on, "
            f"'loco' before: try --service-name {other})")

    def get_fsm(self) -> int:
        self.fsm = int(self.call(API_GET_FSM_ID).get("data", -1))
        return self.fsm

    def set_fsm(self, fsm_id: int) -> None:
        self.call(API_SET_FSM_ID, {"data": int(fsm_id)})

    def require_walking(self) -> int:
        """The FSM id, or :class:`RelayError` when it is not a walking mode (nothing sent)."""
        fsm = self.get_fsm()
        if fsm not in self.walking:
            raise RelayError(
                f"the robot's FSM id is {fsm}, not a walking mode {list(self.walking)}: "
                f"start the built-in locomotion with the remote (or --set-fsm {FSM_START}, "
                "the SDK's Start()) and run the relay again; no velocity was sent")
        self._fsm_asked = time.monotonic()
        return fsm

    def send(self, vx: float, vy: float, wz: float, ttl: float) -> None:
        if self.failure is not None:
            raise BackendFailed(self.failure)
        now = time.monotonic()
        if now - self._fsm_asked >= self.fsm_period_s:
            self._fsm_asked = now
            self.request(API_GET_FSM_ID, track=self._fsm_queries)
        self.request(API_SET_VELOCITY, {"velocity": [vx, vy, wz], "duration": ttl})

    def stop(self) -> None:
        # The SDK's StopMove is SetVelocity(0, 0, 0); a short duration is enough: it is zero.
        self.request(API_SET_VELOCITY, {"velocity": [0.0, 0.0, 0.0], "duration": 1.0},
                     track=self._stops)

    def stats(self) -> dict[str, Any]:
        """What the summary reports: requests per api, answers, error answers, the FSM id."""
        with self._lock:
            return {"service": self.service, "requests": dict(self.requests),
                    "responses": self.responses,
                    "error_codes": [code for _, code in self.errors], "fsm": self.fsm,
                    "failure": self.failure}

    def close(self) -> None:
        try:
            self.stop()
        finally:
            self._stop.set()
            self._thread.join(1.0)
