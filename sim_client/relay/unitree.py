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

RPC: requests on ``rt/api/sport/request``, answers on ``rt/api/sport/response``; the header's
``identity.id`` is a per-request id, ``identity.api_id`` the API: 7105 SetVelocity
(``{"velocity": [vx, vy, omega], "duration": d}``), 7101 SetFsmId (``{"data": id}``), 7001
GetFsmId (answer ``{"data": id}``). Odometry: ``rt/odommodestate`` (``SportModeState_``).
"""

# No ``from __future__ import annotations``: cyclonedds resolves the IDL field types from the
# real annotation objects and cannot resolve builtins (``str``) given as strings.
import json
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import annotations as annotate
from cyclonedds.idl import types
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from sim_client.relay.base import RelayError

if TYPE_CHECKING:
    # mypy reads cyclonedds as untyped (its IDL field annotations are a runtime DSL, see
    # pyproject); this says what the real base class takes: a ``typename`` class keyword.
    class IdlStruct:
        def __init_subclass__(cls, typename: str = "", **kwargs: Any) -> None: ...
else:
    from cyclonedds.idl import IdlStruct

REQUEST_TOPIC = "rt/api/sport/request"
RESPONSE_TOPIC = "rt/api/sport/response"
ODOM_TOPIC = "rt/odommodestate"
API_GET_FSM_ID = 7001
API_SET_FSM_ID = 7101
API_SET_VELOCITY = 7105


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
    would cost the loop a round trip); a reader thread counts answers and remembers the last
    error code, and :meth:`call` waits for one answer (FSM queries at start-up).
    """

    def __init__(self, domain: DdsDomain) -> None:
        self.domain = domain
        self.writer = DataWriter(domain.participant, domain.topic(REQUEST_TOPIC, Request_))
        self.reader = DataReader(domain.participant, domain.topic(RESPONSE_TOPIC, Response_))
        self._next_id = int(time.time() * 1e6)  # unique across restarts, like the SDK's ids
        self._lock = threading.Lock()
        self._answers: dict[int, Response_] = {}
        self._pending: set[int] = set()
        self.responses = 0
        self.last_error: int | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="loco-responses", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            for r in self.reader.take(32):
                if not isinstance(r, Response_):
                    continue
                with self._lock:
                    self.responses += 1
                    if r.header.status.code != 0:
                        self.last_error = r.header.status.code
                    if r.header.identity.id in self._pending:
                        self._answers[r.header.identity.id] = r
            self._stop.wait(0.005)

    def request(self, api_id: int, parameter: dict[str, Any] | None = None,
                wait: bool = False) -> int:
        with self._lock:
            self._next_id += 1
            rid = self._next_id
            if wait:
                self._pending.add(rid)
        req = Request_(header=RequestHeader_(identity=RequestIdentity_(id=rid, api_id=api_id)),
                       parameter=json.dumps(parameter) if parameter is not None else "")
        self.writer.write(req)
        return rid

    def call(self, api_id: int, parameter: dict[str, Any] | None = None,
             timeout: float = 2.0) -> dict[str, Any]:
        """Send one request and wait for its answer; the answer's JSON ``data`` (or ``{}``)."""
        rid = self.request(api_id, parameter, wait=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                r = self._answers.pop(rid, None)
            if r is not None:
                self._pending.discard(rid)
                if r.header.status.code != 0:
                    raise RelayError(f"loco api {api_id} answered code {r.header.status.code}")
                return json.loads(r.data) if r.data else {}
            time.sleep(0.005)
        self._pending.discard(rid)
        raise RelayError(f"no answer from the loco service to api {api_id} in {timeout:.1f} s "
                         "(is the robot on this DDS domain/interface and in built-in mode?)")

    def get_fsm(self) -> int:
        return int(self.call(API_GET_FSM_ID).get("data", -1))

    def set_fsm(self, fsm_id: int) -> None:
        self.call(API_SET_FSM_ID, {"data": int(fsm_id)})

    def send(self, vx: float, vy: float, wz: float, ttl: float) -> None:
        self.request(API_SET_VELOCITY, {"velocity": [vx, vy, wz], "duration": ttl})

    def stop(self) -> None:
        # The SDK's StopMove is SetVelocity(0, 0, 0); a short duration is enough: it is zero.
        self.request(API_SET_VELOCITY, {"velocity": [0.0, 0.0, 0.0], "duration": 1.0})

    def close(self) -> None:
        try:
            self.stop()
        finally:
            self._stop.set()
            self._thread.join(1.0)
