"""Robot profiles: which robot a model describes, its footprint and its command bounds.

A model is fitted on one robot's logs, so it knows that robot: a log upload or a fit can carry
a profile (name, footprint circles in the body frame, body-frame command bounds
``u_min``/``u_max``), and the fitted model stores it. ``/v1/mpc`` and ``/v1/sessions`` use the
model's profile for whatever the request leaves out, so a client that sends no footprint gets
the robot's, not a guess.

``g1`` is the built-in profile (:data:`G1`), the default of every log, fit and model, and the
profile of every model stored before profiles existed (their records have no ``robot``):

* footprint ``g1_measured``: 5 circles on the heading axis covering every collision geom of the
  Unitree G1 over a steady straight walk at 0.5 m/s (measured on the MuJoCo model by
  ``sim_client.g1.world.measure_footprint(k=5, fitted=True, with_sway=False)``; extent
  x -0.19..0.37 m, y +-0.19 m; half width 0.194 m). The geometry only: the pelvis' gait sway
  (0.012 m) is for the MPC's ``margin`` to cover, and clients default to 0.02 m;
* command bounds vx +-0.8 m/s, vy +-0.3 m/s, wz +-0.8 rad/s: the ranges the data collection
  draws (``sim_client.data.commands.CommandConfig``), inside the policy's training ranges
  (+-1 each), i.e. where the policy tracks its command and where a fitted model has data.

The service never imports ``sim_client``; these numbers are the client's robot constants
(``sim_client.g1.constants.G1_MEASURED_FOOTPRINT``, ``G1_COMMAND_BOUNDS``), and a test checks
that the two agree.

Pure: no pydantic, no I/O. :func:`profile_from_dict` validates a profile (raising
:class:`~service.errors.InvalidInput` naming the field, e.g. ``robot.footprint[2].radius``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from service.errors import InvalidInput
from service.mpc.problem import FootprintCircle

#: most circles a profile's footprint may have (the MPC's rows grow with it)
MAX_PROFILE_CIRCLES = 16
#: largest footprint radius / offset and command bound a profile may give (m, m/s, rad/s)
MAX_PROFILE_SIZE = 10.0
MAX_PROFILE_COMMAND = 100.0
#: the name of a profile: letters, digits, ``_-.``, at most this long
MAX_NAME = 64

Bounds = tuple[float, float, float]


@dataclass(frozen=True)
class RobotProfile:
    """A robot as the MPC sees it: body-frame footprint circles and command bounds."""

    name: str
    footprint: tuple[FootprintCircle, ...]
    u_min: Bounds
    u_max: Bounds

    def stored(self) -> dict[str, Any]:
        """The JSON stored with a log or model: a built-in profile by its name alone (so that
        a record reads the built-in of the version reading it: a re-measured footprint reaches
        every g1 model), anything else in full."""
        if BUILTIN.get(self.name) == self:
            return {"name": self.name}
        return self.to_dict()

    def to_dict(self) -> dict[str, Any]:
        """The profile in full, as the API shows it."""
        return {
            "name": self.name,
            "footprint": [{"offset": list(c.offset), "radius": c.radius} for c in self.footprint],
            "u_min": list(self.u_min),
            "u_max": list(self.u_max),
        }


#: the Unitree G1 (see the module docstring for where each number comes from)
G1 = RobotProfile(
    name="g1",
    footprint=tuple(FootprintCircle((dx, 0.0), r) for dx, r in (
        (-0.08, 0.173), (0.001, 0.194), (0.082, 0.192), (0.162, 0.188), (0.243, 0.191),
    )),
    u_min=(-0.8, -0.3, -0.8),
    u_max=(0.8, 0.3, 0.8),
)

BUILTIN: dict[str, RobotProfile] = {G1.name: G1}

#: How much wider than the footprint's half width a session's A* path keeps from the walls when
#: the request gives no ``clearance``: tried in this order, the first that leaves a path
#: winning, the half width itself last. The path is the MPC's reference; one that hugs corners
#: at the half width makes the MPC ride its margin through every turn, where the G1's turning
#: gait is widest (issue 13: maze episodes at margin 0.02 m touched the walls in 10 of 10 with
#: a half-width path, 0 of 10 with +0.1 m; docs/navigation.md, "The A* clearance"). The client
#: mirrors it (``sim_client.g1.constants.PATH_CLEARANCE_EXTRA``; a test checks they agree).
PATH_CLEARANCE_EXTRA: tuple[float, ...] = (0.1, 0.05)
#: The safety margin (m) every footprint circle keeps from the walls when a request to
#: ``/v1/mpc`` or ``/v1/sessions`` gives none: more than the G1's lateral gait sway (0.0124 m),
#: which the footprint, measured in one walking pose, does not contain; 0.02 m with the wider
#: path above is the smallest margin measured collision-free on the paper's maps (25/25,
#: issue 13; docs/navigation.md, "The safety margin"). The client mirrors it
#: (``sim_client.g1.constants.DEFAULT_MARGIN``; a test checks they agree). The pure MPC
#: (``service.mpc.problem.MPCRequest``) keeps the paper's margin 0 as its own default.
DEFAULT_MARGIN = 0.02
#: The MPC's heading weight (``MPCRequest.weight_yaw``, against 10 on position) when a request
#: to ``/v1/mpc`` or ``/v1/sessions`` gives none. The measured G1 footprint is 0.69 m long and
#: 0.39 m wide: a robot that reaches a door or a maze opening side-on (yaw weight 1 let the MPC
#: trade the path's heading for sidesteps) cannot turn there without its long axis hitting the
#: jambs, and stands in front of the opening until the episode ends stuck. Measured on the 32
#: generated maps that failed at weight 1 (issue 13 part E; docs/navigation.md, "Heading
#: weight, relaxed answers and the trust region"): of the 11 stuck there, 2 with 4 (and 25 of
#: the 32 collision-free with the relaxed-answer rule). The pure MPC keeps 1 as its own default.
DEFAULT_WEIGHT_YAW = 4.0
#: The speed limit near the walls (``MPCRequest.slow_distance`` / ``slow_floor``) when a
#: request to ``/v1/mpc`` or ``/v1/sessions`` gives none: within 0.05 m of clearance beyond
#: the margin the command box shrinks in proportion, at the margin to 0.6 of itself forward
#: and 0.4 sideways and turning. The model's error grows with speed; the walls' constraints
#: hold only for its prediction. Measured on the 500 generated maps and the paper's (issue 13
#: part F; docs/navigation.md, "Slower near the walls"): the L and Z corridors' 3 failures
#: with the box unscaled became none; a floor of 0.4 forward let corridor_46 (always in the
#: slow zone) run out of its time limit, 0.6 on every command let the robot touch walls
#: turning. The pure MPC keeps 0 (off) as its own default.
DEFAULT_SLOW_DISTANCE = 0.05
DEFAULT_SLOW_FLOOR: tuple[float, float, float] = (0.6, 0.4, 0.4)
DEFAULT: RobotProfile = G1


def _number(v: Any, field: str, lo: float, hi: float, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise InvalidInput(f"{what} must be a finite number", field=field)
    if not lo <= float(v) <= hi:
        raise InvalidInput(f"{what} must be in [{lo:g}, {hi:g}], got {float(v):g}", field=field)
    return float(v)


def _triple(v: Any, field: str) -> Bounds:
    if not isinstance(v, Sequence) or isinstance(v, str) or len(v) != 3:
        raise InvalidInput("expected [vx, vy, wz]", field=field)
    a, b, c = (_number(x, f"{field}[{i}]", -MAX_PROFILE_COMMAND, MAX_PROFILE_COMMAND,
                       "a command bound") for i, x in enumerate(v))
    return a, b, c


def _footprint(v: Any, field: str) -> tuple[FootprintCircle, ...]:
    if not isinstance(v, Sequence) or isinstance(v, str) or not v:
        raise InvalidInput("expected a non-empty list of {offset: [dx, dy], radius} circles",
                           field=field)
    if len(v) > MAX_PROFILE_CIRCLES:
        raise InvalidInput(f"at most {MAX_PROFILE_CIRCLES} circles, got {len(v)}", field=field)
    out = []
    for i, c in enumerate(v):
        where = f"{field}[{i}]"
        if not isinstance(c, Mapping):
            raise InvalidInput("expected {offset: [dx, dy], radius}", field=where)
        off = c.get("offset", [0.0, 0.0])
        if not isinstance(off, Sequence) or isinstance(off, str) or len(off) != 2:
            raise InvalidInput("offset must be [dx, dy]", field=f"{where}.offset")
        dx, dy = (_number(x, f"{where}.offset[{j}]", -MAX_PROFILE_SIZE, MAX_PROFILE_SIZE,
                          "an offset") for j, x in enumerate(off))
        r = _number(c.get("radius"), f"{where}.radius", 0.0, MAX_PROFILE_SIZE, "radius")
        if r <= 0:
            raise InvalidInput("radius must be > 0", field=f"{where}.radius")
        out.append(FootprintCircle((dx, dy), r))
    return tuple(out)


def profile_from_dict(data: Any, field: str = "robot") -> RobotProfile:
    """A profile from its JSON, validated; the error names the field (``robot.u_max[1]``).

    ``{"name": "g1"}`` (a built-in name alone) is the built-in profile; a built-in name with
    other fields overrides those fields. Any other name needs ``footprint``, ``u_min`` and
    ``u_max``. Bounds must hold the stop command: ``u_min <= 0 <= u_max``, ``u_min < u_max``.
    """
    if not isinstance(data, Mapping):
        raise InvalidInput("a robot profile is an object {name, footprint, u_min, u_max}",
                           field=field)
    unknown = sorted(set(data) - {"name", "footprint", "u_min", "u_max"})
    if unknown:
        raise InvalidInput(f"unknown profile field {unknown[0]!r} (name, footprint, u_min, "
                           "u_max)", field=f"{field}.{unknown[0]}")
    name = data.get("name")
    if not (isinstance(name, str) and 0 < len(name) <= MAX_NAME
            and all(ch.isalnum() or ch in "_-." for ch in name)):
        raise InvalidInput(f"name must be 1-{MAX_NAME} letters, digits or _-.",
                           field=f"{field}.name")
    base = BUILTIN.get(name)
    if base is None:
        missing = [k for k in ("footprint", "u_min", "u_max") if data.get(k) is None]
        if missing:
            raise InvalidInput(
                f"{missing[0]} is required for a robot that is not built in "
                f"({', '.join(sorted(BUILTIN))} are)", field=f"{field}.{missing[0]}")
    fp = (_footprint(data["footprint"], f"{field}.footprint")
          if data.get("footprint") is not None else base.footprint if base else ())
    lo = _triple(data["u_min"], f"{field}.u_min") if data.get("u_min") is not None else (
        base.u_min if base else (0.0, 0.0, 0.0))
    hi = _triple(data["u_max"], f"{field}.u_max") if data.get("u_max") is not None else (
        base.u_max if base else (0.0, 0.0, 0.0))
    for i in range(3):
        if lo[i] > 0:
            raise InvalidInput("u_min must be <= 0 (the stop command must be allowed)",
                               field=f"{field}.u_min[{i}]")
        if hi[i] < 0:
            raise InvalidInput("u_max must be >= 0 (the stop command must be allowed)",
                               field=f"{field}.u_max[{i}]")
        if not lo[i] < hi[i]:
            raise InvalidInput("u_max must be above u_min", field=f"{field}.u_max[{i}]")
    return RobotProfile(name=name, footprint=fp, u_min=lo, u_max=hi)


def stored_profile(meta: Mapping[str, Any]) -> RobotProfile:
    """The profile of a stored log or model record: its ``robot``, or :data:`DEFAULT` (g1) for
    records written before profiles existed (or without one)."""
    raw = meta.get("robot")
    return DEFAULT if raw is None else profile_from_dict(raw, "robot")


def common_profile(profiles: Sequence[RobotProfile], field: str = "logs") -> RobotProfile:
    """The one profile of a fit's logs: a model describes one robot, so logs of different
    robots cannot be fitted together (422 naming ``field``); no logs -> :data:`DEFAULT`."""
    if not profiles:
        return DEFAULT
    first = profiles[0]
    for i, p in enumerate(profiles[1:], start=1):
        if p != first:
            raise InvalidInput(
                f"the logs describe different robots ({first.name!r} and {p.name!r} at "
                f"{field}[{i}]); fit one robot's logs, or give the fit's `robot` explicitly",
                field=f"{field}[{i}]")
    return first
