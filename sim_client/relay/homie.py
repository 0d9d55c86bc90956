"""HOMIE policy backend over LCM: channel ``pedal_command``, type ``command_lcmt``
(``struct command_lcmt { double command[4]; }``: vx, vy, yaw rate, height).

HOMIE keeps the last command forever, so this backend republishes from its own thread at
``rate_hz`` (50 Hz): the current command until its ttl ends, zeros (at the standing height)
afterwards and after :meth:`stop`. The LCM encoding is written here (no generated code): an
8-byte big-endian fingerprint, then the 4 doubles big-endian, per the LCM type specification.
The member name enters the fingerprint: HOMIE's is ``command`` (fingerprint
0xa0f4525d5254afa0); any other name gives another fingerprint, on which HOMIE's generated
``decode`` raises inside its single LCM receive thread and kills it (issue 12), so its policy
then runs on frozen state. The name stays a parameter (``--homie-member``) for a fork that
renamed it; tests/sim_client/relay/test_homie.py checks the encoding against ``lcm-gen``'s
output and a HOMIE-style receiver against our traffic.
"""

from __future__ import annotations

import struct
import threading
import time

DEFAULT_URL = "udpm://239.255.76.67:7667?ttl=255"
CHANNEL = "pedal_command"
DEFAULT_HEIGHT = 0.74
#: the member name of HOMIE's ``command_lcmt``
DEFAULT_MEMBER = "command"


def _hash_update(v: int, c: int) -> int:
    # lcm-gen's hash_update on a signed int64: ((v << 8) ^ (v >> 55)) + c, arithmetic shift.
    v = ((v << 8) ^ (v >> 55)) + c
    v &= 0xFFFFFFFFFFFFFFFF
    return v - (1 << 64) if v >= 1 << 63 else v


def _hash_string(v: int, s: str) -> int:
    v = _hash_update(v, len(s))
    for ch in s.encode():
        v = _hash_update(v, ch if ch < 128 else ch - 256)  # C char is signed
    return v


def lcm_fingerprint(members: list[tuple[str, str, list[str]]]) -> int:
    """Fingerprint of an LCM struct of primitive members ``(name, type, dims)``.

    lcm-gen's base hash (0x12345678, then per member its name, its primitive type name, the
    number of dimensions and each dimension's mode (0 = constant) and size), rotated left by one
    bit as the generated ``_get_hash_recursive`` does for a struct without nested types.
    """
    v = 0x12345678
    for name, typ, dims in members:
        v = _hash_string(v, name)
        v = _hash_string(v, typ)
        v = _hash_update(v, len(dims))
        for d in dims:
            v = _hash_update(v, 0)
            v = _hash_string(v, d)
    v &= 0xFFFFFFFFFFFFFFFF
    return ((v << 1) & 0xFFFFFFFFFFFFFFFF) + (v >> 63)


def encode_command(values: tuple[float, float, float, float],
                   member: str = DEFAULT_MEMBER) -> bytes:
    """``command_lcmt`` bytes for (vx, vy, yaw rate, height)."""
    fp = lcm_fingerprint([(member, "double", ["4"])])
    return struct.pack(">Q4d", fp, *values)


def decode_command(data: bytes,
                   member: str = DEFAULT_MEMBER) -> tuple[float, float, float, float]:
    """Inverse of :func:`encode_command` (raises ValueError on a wrong fingerprint)."""
    fp, *vals = struct.unpack(">Q4d", data)
    if fp != lcm_fingerprint([(member, "double", ["4"])]):
        raise ValueError("not a command_lcmt message (fingerprint mismatch)")
    return tuple(vals)


class HomieBackend:
    """:class:`~sim_client.relay.base.Backend` publishing ``pedal_command`` at ``rate_hz``."""

    def __init__(self, url: str = DEFAULT_URL, channel: str = CHANNEL,
                 height: float = DEFAULT_HEIGHT, rate_hz: float = 50.0,
                 member: str = DEFAULT_MEMBER) -> None:
        import lcm

        self.lcm = lcm.LCM(url)
        self.channel = channel
        self.height = height
        self.member = member
        self.period = 1.0 / rate_hz
        self._lock = threading.Lock()
        self._cmd = (0.0, 0.0, 0.0)
        self._until = 0.0  # monotonic time the current command expires
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="homie-pub", daemon=True)
        self._thread.start()

    def _publish(self, cmd: tuple[float, float, float]) -> None:
        self.lcm.publish(self.channel, encode_command((*cmd, self.height), self.member))

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            with self._lock:
                cmd = self._cmd if time.monotonic() < self._until else (0.0, 0.0, 0.0)
            self._publish(cmd)

    def send(self, vx: float, vy: float, wz: float, ttl: float) -> None:
        with self._lock:
            self._cmd = (vx, vy, wz)
            self._until = time.monotonic() + ttl
        self._publish((vx, vy, wz))  # at once: do not wait up to one publisher period

    def stop(self) -> None:
        with self._lock:
            self._cmd = (0.0, 0.0, 0.0)
            self._until = 0.0
        self._publish((0.0, 0.0, 0.0))

    def close(self) -> None:
        self.stop()
        self._stop.set()
        self._thread.join(1.0)
        self._publish((0.0, 0.0, 0.0))  # the last word HOMIE keeps must be zero
