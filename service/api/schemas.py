"""Pydantic request/response models of the HTTP API (the boundary only; the core never sees them).

Split by use: ``*Body`` = what a client sends, ``*Public`` = what the API returns.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from service.geometry import MAX_COORDINATE
from service.koopman.spec import ModelKind
from service.mpc.problem import DEFAULT_SOLVER, DEFAULT_SUBSTEPS, MAX_SUBSTEPS
from service.robot import (
    DEFAULT_MARGIN,
    DEFAULT_SLOW_DISTANCE,
    DEFAULT_SLOW_FLOOR,
    DEFAULT_WEIGHT_YAW,
    PATH_CLEARANCE_EXTRA,
)

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
#: a world coordinate, heading or length (m, rad): finite and within +-MAX_COORDINATE, so that
#: no sum, difference or square of two of them overflows (bounds of +-1e308 used to)
Coordinate = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_COORDINATE, le=MAX_COORDINATE)]
#: a body velocity or command (m/s, rad/s); 100 is far beyond any walking robot, and keeps a
#: cubic dictionary's terms (1e6) and the MPC's costs finite
MAX_VELOCITY = 100.0
Velocity = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_VELOCITY, le=MAX_VELOCITY)]
#: a positive length (m), bounded like coordinates
Length = Annotated[float, Field(allow_inf_nan=False, gt=0, le=MAX_COORDINATE)]
NonNegLength = Annotated[float, Field(allow_inf_nan=False, ge=0, le=MAX_COORDINATE)]


class Body(BaseModel):
    """Base of every request body: unknown fields are refused, and types are strict (``true``
    is no number, ``"1"`` no integer, ``1.5`` no integer): what the OpenAPI document says is
    exactly what is accepted."""

    model_config = ConfigDict(extra="forbid", strict=True)


class ErrorDetail(BaseModel):
    code: str
    message: str
    field: str | None = None


class ErrorBody(BaseModel):
    detail: ErrorDetail


class CorruptItem(BaseModel):
    id: str
    error: str


# ---------------------------------------------------------------- health


class SolverProcesses(BaseModel):
    configured: int = Field(description="KOOPNAV_SESSION_WORKERS")
    ready: int = Field(description="started and answering; fewer while one (re)starts, and "
                       "then its sessions' steps are solved in the server")


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    version: str
    solvers: list[str] = Field(
        default_factory=list,
        description="QP backends installed on this server (the default, "
        f'"{DEFAULT_SOLVER}", is a core dependency); "ipopt" is listed when CasADi is installed')
    solver_processes: SolverProcesses | None = Field(
        default=None, description="the child processes that solve sessions' steps under load "
        "(docs/planning.md); null when the server runs none (KOOPNAV_SESSION_WORKERS=0, or a "
        "cluster replica)")


# ---------------------------------------------------------------- robot profiles

Point = Annotated[list[Coordinate], Field(min_length=2, max_length=2, description="[x, y] (m)")]


class FootprintCircleBody(Body):
    """One circle of the robot footprint, at ``offset`` [dx, dy] in the robot's body frame."""

    offset: Point = Field(default_factory=lambda: [0.0, 0.0])
    radius: Annotated[float, Field(allow_inf_nan=False, gt=0, le=10)]


Command = Annotated[list[Velocity], Field(min_length=3, max_length=3)]


class RobotProfileBody(Body):
    """Which robot a log or model describes (``service.robot``): its footprint and command
    bounds. ``{"name": "g1"}`` is the built-in Unitree G1 (5 measured circles, half width
    0.194 m; vx +-0.8, vy +-0.3, wz +-0.8); another name needs all three other fields."""

    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$",
                      description='"g1" (built in) or your robot\'s name')
    footprint: list[FootprintCircleBody] | None = Field(
        default=None, min_length=1, max_length=16,
        description="body-frame circles covering the robot; default: the built-in's")
    u_min: Command | None = Field(default=None, description="lowest body-frame command "
                                  "[vx, vy, wz] (<= 0); default: the built-in's")
    u_max: Command | None = Field(default=None, description="highest body-frame command "
                                  "[vx, vy, wz] (>= 0); default: the built-in's")


class RobotProfilePublic(BaseModel):
    """A stored robot profile (a model without one, fitted before profiles existed, shows g1)."""

    name: str
    footprint: list[dict[str, Any]]
    u_min: list[float]
    u_max: list[float]


# ---------------------------------------------------------------- logs


class LogPublic(BaseModel):
    id: str
    samples: int
    rate_hz: float
    duration_s: float
    has_phase: bool
    filename: str | None = None
    created_at: str
    sha256: str | None = None
    #: the robot the log was recorded on (logs uploaded without one: g1)
    robot: RobotProfilePublic | None = None


class LogList(BaseModel):
    items: list[LogPublic]
    #: stored logs that failed their checksum (listed so an operator can see them)
    corrupt: list[CorruptItem] = []


# ---------------------------------------------------------------- fits


class ModelBody(Body):
    """Any subset of ``service.koopman.spec.ModelSpec``; omitted fields take its defaults."""

    kind: ModelKind | None = None
    poly_degree: int | None = Field(default=None, ge=1, le=3)
    cross: bool | None = None
    trig: bool | None = None
    phase: bool | None = None
    spectral_clipping: bool | None = None
    ridge: FiniteFloat | None = Field(default=None, ge=0, le=1e12)
    hidden: list[Annotated[int, Field(ge=1, le=4096)]] | None = Field(default=None, max_length=8)
    epochs: int | None = Field(default=None, ge=1, le=100_000, description="MLP epochs; "
                               "epochs x samples x parameters is capped (KOOPNAV_MAX_MLP_WORK)")
    learning_rate: FiniteFloat | None = Field(default=None, gt=0, le=10)
    batch_size: int | None = Field(default=None, ge=1, le=1_000_000)
    max_train_samples: int | None = Field(default=None, ge=1, le=10_000_000)


class FitBody(Body):
    """A fit (one model) or sweep (``model`` is then the base of the grid) request."""

    logs: list[str] = Field(default_factory=list, description="ids of stored logs")
    model: ModelBody = Field(default_factory=ModelBody)
    dt: FiniteFloat | None = Field(default=None, gt=0, le=3600, description="model step in seconds")
    window: int | None = Field(default=None, ge=2, le=10_000, description="steps per window")
    window_stride: int | None = Field(default=None, ge=1, le=1_000_000,
                                      description="raw samples between starts")
    validation_fraction: FiniteFloat | None = Field(default=None, ge=0, lt=1)
    seed: int | None = Field(default=None, ge=0, le=2**32 - 1)
    rollout_horizon: int | None = Field(default=None, ge=1, le=1000)
    robot: RobotProfileBody | None = Field(
        default=None, description="the robot the logs come from; stored with the model, whose "
        "MPC and sessions then use its footprint and command bounds by default. Omitted: the "
        "logs' profile (they must agree), g1 for logs uploaded without one")


class FitAccepted(BaseModel):
    job_id: str
    log_ids: list[str]
    status: str = "queued"
    #: what the service decided for the caller (e.g. a one-log fit without a validation split)
    notes: list[str] = []


# ---------------------------------------------------------------- jobs


class JobPublic(BaseModel):
    id: str
    kind: Literal["fit", "sweep"]
    status: Literal["queued", "running", "succeeded", "failed", "cancelled"]
    progress: float
    message: str | None = None
    model_id: str | None = None
    model_ids: list[str] | None = None
    leaderboard: list[dict[str, Any]] | None = None
    error: str | None = None
    #: attempts started: more than 1 when a distributed queue retried the job after the
    #: worker running it died (docs/scaling.md)
    attempt: int = 0
    created_at: str
    updated_at: str
    request: dict[str, Any]


class JobList(BaseModel):
    items: list[JobPublic]
    corrupt: list[CorruptItem] = []


# ---------------------------------------------------------------- models


class ModelSummary(BaseModel):
    id: str
    kind: str
    #: the robot the model describes (models fitted before profiles existed: g1)
    robot: RobotProfilePublic | None = None
    label: str | None = None
    spec: dict[str, Any]
    state_dim: int | None = None
    lift_dim: int | None = None
    dt: float
    metrics: dict[str, Any] = {}
    transitions: dict[str, Any] = {}
    fit_seconds: float | None = None
    dataset: dict[str, Any] = {}
    created_at: str
    job_id: str | None = None
    log_ids: list[str] = []


class Eigenvalues(BaseModel):
    before: list[list[float | None]] | None = None
    after: list[list[float | None]] | None = None


class ModelPublic(ModelSummary):
    A: list[list[float | None]] | None = None
    B: list[list[float | None]] | None = None
    eigenvalues: Eigenvalues | None = None
    clipping: dict[str, Any] | None = None
    info: dict[str, Any] = {}


class ModelList(BaseModel):
    items: list[ModelSummary]
    corrupt: list[CorruptItem] = []


class RobotState(Body):
    """Pose in the world frame, velocities in the body frame, optional gait phase in [0, 1)."""

    px: Coordinate
    py: Coordinate
    yaw: Coordinate
    vx: Velocity
    vy: Velocity
    wz: Velocity
    phase: FiniteFloat | None = Field(default=None, ge=0, lt=1)


class PredictBody(Body):

    state: RobotState
    commands: list[Annotated[list[Velocity], Field(min_length=3, max_length=3)]] = Field(
        min_length=1, max_length=10_000, description="body-frame [vx, vy, wz] per model step"
    )


class PredictedState(BaseModel):
    px: float
    py: float
    yaw: float
    vx: float
    vy: float
    wz: float
    phase: float | None = None


class PredictOut(BaseModel):
    model_id: str
    dt: float
    #: the initial state followed by one state per command (H + 1 entries)
    states: list[PredictedState]


# ---------------------------------------------------------------- obstacles (MPC, plan, sessions)


#: the ``type`` tags of the obstacle union. ``service.api.errors.field_path`` drops them from
#: error locations, so a bad radius is reported as ``obstacles[3].radius``, not
#: ``obstacles[3].circle.radius``.
OBSTACLE_TYPES: tuple[str, ...] = ("circle", "box", "polygon", "segment")


def _tag_required(schema: dict[str, Any]) -> None:
    """Keep the discriminator ``type`` in ``required`` (OpenAPI wants the discriminator
    property required, and the server needs it to pick the shape) while its default (the one
    value it can take) lets generated clients fill it in (``CircleObstacle(center=..,
    radius=..)`` sends ``"type": "circle"``)."""
    schema["required"] = ["type", *[r for r in schema.get("required", []) if r != "type"]]


class _Obstacle(Body):
    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_tag_required)


class CircleObstacle(_Obstacle):
    type: Literal["circle"] = "circle"
    center: Point
    radius: Length


class BoxObstacle(_Obstacle):
    """A rectangle of full ``size`` [width, height] centred at ``center``, rotated by ``yaw``."""

    type: Literal["box"] = "box"
    center: Point
    size: Annotated[list[Length], Field(min_length=2, max_length=2)]
    yaw: Coordinate = 0.0


class PolygonObstacle(_Obstacle):
    """A convex polygon (either orientation)."""

    type: Literal["polygon"] = "polygon"
    vertices: list[Point] = Field(min_length=3, max_length=1000)


class SegmentObstacle(_Obstacle):
    """A line segment (a wall without thickness)."""

    type: Literal["segment"] = "segment"
    a: Point
    b: Point


ObstacleBody = Annotated[
    CircleObstacle | BoxObstacle | PolygonObstacle | SegmentObstacle,
    Field(discriminator="type"),
]


#: static ceilings (parse cost); the configured caps (``Settings.max_*``) are checked by the routes
_MAX_ITEMS = 100_000


# ---------------------------------------------------------------- plan


class PlanBody(Body):

    bounds: Annotated[list[Coordinate], Field(min_length=4, max_length=4)] = Field(
        description="[xmin, ymin, xmax, ymax] (m)"
    )
    obstacles: list[ObstacleBody] = Field(default_factory=list, max_length=_MAX_ITEMS)
    start: Point
    goal: Point
    clearance: NonNegLength = Field(default=0.2, description="inflation radius (m)")
    resolution: Length = Field(default=0.05, description="grid cell side (m); cells x obstacle "
                               "edges are capped (KOOPNAV_MAX_GRID_CELLS, KOOPNAV_MAX_PLAN_WORK)")


class PlanOut(BaseModel):
    waypoints: list[list[float]]
    length: float


# ---------------------------------------------------------------- mpc


class _ControllerFields(Body):
    """What the MPC needs besides the state and reference (shared by /v1/mpc and sessions)."""

    model_id: str
    obstacles: list[ObstacleBody] = Field(default_factory=list, max_length=_MAX_ITEMS)
    footprint: list[FootprintCircleBody] | None = Field(
        default=None, min_length=1, max_length=1000,
        description="body-frame circles the obstacle constraints keep clear (m). Omitted: the "
        "model's robot profile's footprint (for g1, the default of every model: 5 circles "
        "measured on the MuJoCo G1 while walking, arms included, half width 0.194 m); never a "
        "guess smaller than the robot, which is what used to let the G1's hands hit walls"
    )
    u_min: Command | None = Field(
        default=None, description="lowest body-frame command [vx, vy, wz] (<= 0). Omitted: "
        "the model's robot profile's (g1: [-0.8, -0.3, -0.8], the range the data collection "
        "drew, so the model has data there and the policy tracks it)")
    u_max: Command | None = Field(
        default=None, description="highest body-frame command [vx, vy, wz] (>= 0). Omitted: "
        "the model's robot profile's (g1: [0.8, 0.3, 0.8])")
    horizon: int = Field(default=4, ge=1, description="steps of the model's dt")
    speed: FiniteFloat = Field(default=0.4, gt=0, le=MAX_VELOCITY,
                               description="nominal speed along the path (m/s)")
    cbf_gamma: FiniteFloat | None = Field(
        default=None, ge=0, lt=1,
        description="discrete CBF h(x_{k+1}) >= gamma h(x_k), gamma in [0, 1); null: plain "
        "distance constraints"
    )
    substeps: int = Field(
        default=DEFAULT_SUBSTEPS, ge=0, le=MAX_SUBSTEPS,
        description="footprint positions interpolated on each segment of the prediction (current "
        "pose -> step 1, step k -> k + 1) that get the obstacle constraint too, linearised like "
        "the steps'; 0 = the paper's constraint at the steps only. The steps are the model's dt "
        "(0.5 s) apart, and between them the footprint can cut a wall corner that both steps "
        f"clear. Default {DEFAULT_SUBSTEPS}, measured on generated maps (docs/navigation.md): "
        "collision-free 94 % of 100 episodes against 82 % with 0, wall contacts 19 against 50 "
        "ticks, solve time about 2x. On segment 0 the bound is h >= (1 - s) min(h_0, 0): a robot "
        "already inside its margin leaves it along the segment. With cbf_gamma the sub-steps get "
        "the plain constraint (the decay stays between steps); the IPOPT solver constrains the "
        "steps only")
    solver: str = Field(default=DEFAULT_SOLVER, min_length=1, max_length=64,
                        description=f'"{DEFAULT_SOLVER}" (default, dense active-set QP), "osqp", '
                        '"piqp", "clarabel", "ipopt" (the paper\'s NLP) or another registered '
                        'backend')
    margin: NonNegLength = Field(
        default=DEFAULT_MARGIN,
        description=f"extra clearance (m) each footprint circle keeps from the obstacles; default "
        f"{DEFAULT_MARGIN}: more than the G1's gait sway (1.2 cm), the smallest margin measured "
        "collision-free in the simulator with the default footprint and path (0 is the paper's)")
    weight_yaw: float = Field(
        default=DEFAULT_WEIGHT_YAW, ge=0, le=1e3,
        description=f"tracking weight on the heading error (rad^2), against 10 on the position "
        f"error (m^2); default {DEFAULT_WEIGHT_YAW:g}: the G1's measured footprint is 0.69 m long "
        "and 0.39 m wide, and with a weak heading weight the MPC sidesteps up to doors side-on, "
        "where the robot cannot turn (measured on generated maps, docs/navigation.md: of the 11 "
        "maps where the robot ended stuck with 1, 2 with 4); 1 is the pure MPC's default")
    slow_distance: float = Field(
        default=DEFAULT_SLOW_DISTANCE, ge=0, le=10,
        description="speed limit near the walls: when the current pose's clearance c (the "
        "footprint's least distance to an obstacle, beyond radius and margin) is below this (m), "
        "the command box [u_min, u_max] is scaled by max(slow_floor, c / slow_distance) per "
        "command. "
        f"Default {DEFAULT_SLOW_DISTANCE:g}: the model's error grows with speed, and on generated "
        "L and Z corridors (docs/navigation.md) it took the failures from 3 in 100 to none; 0 "
        "switches it off (the pure MPC's default)")
    slow_floor: list[Annotated[float, Field(gt=0, le=1)]] = Field(
        default_factory=lambda: list(DEFAULT_SLOW_FLOOR), min_length=3, max_length=3,
        description="the smallest scale of the command box near the walls, per command [vx, vy, "
        f"wz] (default {list(DEFAULT_SLOW_FLOOR)}: with the g1 profile at the margin "
        f"{DEFAULT_SLOW_FLOOR[0] * 0.8:.2f} m/s forward, {DEFAULT_SLOW_FLOOR[1] * 0.3:.2f} m/s "
        f"sideways, {DEFAULT_SLOW_FLOOR[2] * 0.8:.2f} rad/s)")


class MPCBody(_ControllerFields):
    state: RobotState
    reference: list[Point] = Field(min_length=1, max_length=_MAX_ITEMS,
                                   description="world-frame waypoints to follow")
    last_command: Command = Field(default_factory=lambda: [0.0, 0.0, 0.0],
                                  description="the command applied last (body frame)")
    warm_start: list[Command] | None = Field(
        default=None, max_length=_MAX_ITEMS, description="previous commands (H x 3), optional"
    )


class MPCOut(BaseModel):
    status: Literal["optimal", "relaxed", "infeasible"]
    #: body-frame [vx, vy, wz] per step; apply the first
    commands: list[list[float]]
    #: world-frame [x, y, yaw] after each command
    predicted: list[list[float]]
    solve_ms: float
    iterations: int
    #: min over steps, footprint circles and obstacles of (signed distance - radius) of the
    #: prediction; 1e9 without obstacles
    min_clearance: float | None = None
    violation: float = 0.0
    solver: str = ""
    message: str = ""


# ---------------------------------------------------------------- sessions


#: the A* clearances a session tries beyond the half width, in words
_EXTRAS = ", else plus ".join(f"{e:g} m" for e in PATH_CLEARANCE_EXTRA)


class SessionBody(_ControllerFields):
    bounds: Annotated[list[Coordinate], Field(min_length=4, max_length=4)] | None = Field(
        default=None,
        description="[xmin, ymin, xmax, ymax] (m) of the planning map; required unless `path`"
    )
    goal: Point | None = Field(
        default=None, description="where to go (A* plans to it); required unless `path`"
    )
    start: Point | None = Field(
        default=None, description="plan from here now; omitted: plan from the first state"
    )
    path: list[Point] | None = Field(
        default=None, min_length=2, max_length=_MAX_ITEMS,
        description="follow these world-frame waypoints instead of planning (e.g. a closed "
        "loop driven several times); the goal is the last point, reached on the last segment. "
        "Excludes `goal` and `start`",
    )
    clearance: NonNegLength | None = Field(
        default=None,
        description="A* inflation (m); default: the footprint's half width across its heading "
        "(max |dy| + r; the robot walks along the path, and the MPC keeps the whole footprint "
        f"plus `margin` clear) plus {_EXTRAS}, else the half width itself: the "
        "first that leaves a path. A path at the half width hugs every corner and the MPC "
        "rides its margin through the turns (measured: maze episodes touched the walls 10 of "
        "10 times, 0 of 10 with + 0.1 m); the narrow passages still get the half width. The "
        "circumscribed radius would close doors the robot fits through (g1: 0.46 m, no 80 cm "
        "passage). A start (the robot's pose) closer to a wall than the clearance is no error: "
        "the path first leads away from it to the nearest free cell without coming closer",
    )
    resolution: Length | None = Field(default=None, description="A* grid cell (m)")
    goal_tolerance: Length = Field(default=0.2, description="goal reached within (m)")


class SessionCreated(BaseModel):
    id: str
    #: null until the first step when no ``start`` was given
    waypoints: list[list[float]] | None = None


class SessionPublic(BaseModel):
    id: str
    model_id: str
    goal: list[float]
    #: true when the client gave the waypoints (``path``), false when A* planned them
    given_path: bool = False
    waypoints: list[list[float]] | None = None
    steps: int
    goal_reached: bool
    last_command: list[float]
    #: a session not stepped or read for this long (s) is dropped
    idle_timeout_s: float


class StepBody(Body):

    state: RobotState


class StepOut(MPCOut):
    goal_reached: bool
    distance_to_goal: float
    waypoints: list[list[float]]
    path_remaining: float = Field(
        description="arc length (m) from the robot's nearest point on the path to its end"
    )
