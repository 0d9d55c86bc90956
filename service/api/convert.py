"""Request bodies -> core objects (and back) for the MPC, plan and session routes.

Shared by ``routes/{mpc,plan,sessions}.py`` so that every route validates obstacles, checks the
configured caps and renders an ``MPCResult`` the same way, with the same field names in errors.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np
from pydantic import BaseModel, ValidationError

from models_store import Listing, ObjectNotFound, Store
from service.api.model_cache import ModelCache
from service.api.schemas import (
    BoxObstacle,
    CircleObstacle,
    FootprintCircleBody,
    ObstacleBody,
    PolygonObstacle,
    RobotProfileBody,
    RobotState,
)
from service.arrays import FloatArray
from service.core.config import Settings
from service.errors import CorruptData, InvalidInput, NotFound, SolverError
from service.geometry import Box, Circle, Obstacle, Polygon, Segment, validate, vertex_count
from service.koopman.models import DynamicsModel
from service.mpc.problem import FootprintCircle, MPCResult
from service.robot import RobotProfile, profile_from_dict, stored_profile


def obstacles(bodies: Sequence[ObstacleBody], settings: Settings) -> tuple[Obstacle, ...]:
    """Pydantic obstacles -> ``service.geometry`` shapes, validated (``obstacles[i].radius``)."""
    if len(bodies) > settings.max_obstacles:
        raise InvalidInput(
            f"{len(bodies)} obstacles exceed the cap of {settings.max_obstacles}",
            field="obstacles",
        )
    out: list[Obstacle] = []
    for i, b in enumerate(bodies):
        obs: Obstacle
        if isinstance(b, CircleObstacle):
            obs = Circle((b.center[0], b.center[1]), b.radius)
        elif isinstance(b, BoxObstacle):
            obs = Box((b.center[0], b.center[1]), (b.size[0], b.size[1]), b.yaw)
        elif isinstance(b, PolygonObstacle):
            obs = Polygon(tuple((v[0], v[1]) for v in b.vertices))
        else:
            obs = Segment((b.a[0], b.a[1]), (b.b[0], b.b[1]))
        validate(obs, field=f"obstacles[{i}]")
        out.append(obs)
    vertices = sum(vertex_count(o) for o in out)
    if vertices > settings.max_obstacle_vertices:
        raise InvalidInput(
            f"the obstacles have {vertices} vertices together, above the cap of "
            f"{settings.max_obstacle_vertices} (KOOPNAV_MAX_OBSTACLE_VERTICES)",
            field="obstacles",
        )
    return tuple(out)


def check_mpc_size(horizon: int, circles: int, n_obstacles: int, settings: Settings) -> None:
    """Refuse an MPC problem whose distance rows (horizon x footprint circles x obstacles)
    exceed ``max_mpc_rows``, before anything is built: each row is a dense QP row and, in the
    slack relaxation, a variable, so the solver's cost grows with its cube. The sub-knot rows
    (``substeps``) are not counted: they exist only within 0.25 m of an obstacle
    (``constraints.SUBKNOT_PRUNE``) and share the knots' slack variables, and a QP too large
    for the time budget is still refused before it is built (``qp.dense_solve_seconds``)."""
    rows = horizon * circles * n_obstacles
    if rows > settings.max_mpc_rows:
        raise InvalidInput(
            f"horizon {horizon} x {circles} footprint circle(s) x {n_obstacles} obstacles = "
            f"{rows} distance constraints, above the cap of {settings.max_mpc_rows} "
            "(KOOPNAV_MAX_MPC_ROWS); send only the obstacles near the robot or a shorter horizon",
            field="obstacles",
        )


def footprint(bodies: Sequence[FootprintCircleBody], settings: Settings
              ) -> tuple[FootprintCircle, ...]:
    """Footprint circles as ``service.mpc.problem.FootprintCircle`` (body frame)."""
    if len(bodies) > settings.max_footprint_circles:
        raise InvalidInput(
            f"{len(bodies)} footprint circles exceed the cap of {settings.max_footprint_circles}",
            field="footprint",
        )
    return tuple(FootprintCircle((b.offset[0], b.offset[1]), b.radius) for b in bodies)


def robot_profile(body: RobotProfileBody | None, field: str = "robot") -> RobotProfile | None:
    """A request's robot profile, validated (errors name ``robot.<field>``); None if omitted."""
    if body is None:
        return None
    return profile_from_dict(body.model_dump(exclude_none=True), field)


def with_robot(meta: dict[str, Any]) -> dict[str, Any]:
    """A stored log/model record with its ``robot`` filled in (records written before
    profiles existed describe the built-in g1). A stored profile that no longer validates is
    left as it is (the public schema then reports the record as corrupt, if it must)."""
    try:
        return {**meta, "robot": stored_profile(meta).to_dict()}
    except InvalidInput:
        return meta


def listing_with_robot(listing: Listing) -> Listing:
    """:func:`with_robot` over a listing's items."""
    return Listing(items=[with_robot(m) for m in listing.items], corrupt=list(listing.corrupt))


def controller_defaults(
    footprint_bodies: Sequence[FootprintCircleBody] | None,
    u_min: Sequence[float] | None,
    u_max: Sequence[float] | None,
    profile: Callable[[], RobotProfile],
    settings: Settings,
) -> tuple[tuple[FootprintCircle, ...], FloatArray, FloatArray]:
    """The footprint and command bounds of an MPC or session request: what the request gives,
    else the model's robot profile's (``profile`` is called only when something is missing)."""
    need = footprint_bodies is None or u_min is None or u_max is None
    prof = profile() if need else None
    if footprint_bodies is not None:
        fp = footprint(footprint_bodies, settings)
    else:
        assert prof is not None
        fp = prof.footprint
        if len(fp) > settings.max_footprint_circles:
            raise InvalidInput(
                f"the model's robot profile {prof.name!r} has {len(fp)} footprint circles, "
                f"above the cap of {settings.max_footprint_circles}; send a footprint",
                field="footprint")
    lo = np.asarray(u_min if u_min is not None else prof.u_min if prof else (), dtype=np.float64)
    hi = np.asarray(u_max if u_max is not None else prof.u_max if prof else (), dtype=np.float64)
    return fp, lo, hi


def check_horizon(horizon: int, settings: Settings) -> None:
    if horizon > settings.max_horizon:
        raise InvalidInput(f"horizon {horizon} exceeds the cap of {settings.max_horizon}",
                           field="horizon")


def check_reference(points: Sequence[Sequence[float]], settings: Settings,
                    field: str = "reference") -> FloatArray:
    if len(points) > settings.max_reference_points:
        raise InvalidInput(
            f"{len(points)} {field} points exceed the cap of {settings.max_reference_points}",
            field=field,
        )
    return np.asarray(points, dtype=np.float64).reshape(-1, 2)


def state_vector(s: RobotState) -> FloatArray:
    """(7,) px, py, yaw, vx, vy, wz, phase (nan when unknown), as the core expects."""
    return np.array([s.px, s.py, s.yaw, s.vx, s.vy, s.wz, np.nan if s.phase is None else s.phase])


def load_model(store: Store, cache: ModelCache, model_id: str) -> DynamicsModel:
    """The model for ``model_id``; a 404 names ``model_id`` (the store's own error says ``id``)."""
    try:
        return cache.get(store, model_id)
    except ObjectNotFound as exc:
        raise NotFound(exc.message, field="model_id") from None


def model_profile(store: Store, cache: ModelCache, model_id: str) -> RobotProfile:
    """The robot profile of ``model_id`` (404 naming ``model_id`` if it is gone)."""
    try:
        return cache.profile(store, model_id)
    except ObjectNotFound as exc:
        raise NotFound(exc.message, field="model_id") from None


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(float(x)) else None


def mpc_result(result: MPCResult) -> dict[str, Any]:
    """``MPCResult`` -> the JSON of ``MPCOut``.

    Non-finite commands or predictions cannot be sent as JSON and are no safe answer either:
    they are reported as a solver failure (503) rather than a serialisation 500.
    """
    commands = np.asarray(result.commands, dtype=np.float64).reshape(-1, 3)
    predicted = np.asarray(result.predicted, dtype=np.float64).reshape(-1, 3)
    if not (np.all(np.isfinite(commands)) and np.all(np.isfinite(predicted))):
        raise SolverError(f"the {result.solver} solver returned non-finite "
                          "commands or predictions")
    return {
        "status": result.status,
        "commands": commands.tolist(),
        "predicted": predicted.tolist(),
        "solve_ms": float(result.solve_ms),
        "iterations": int(result.iterations),
        "min_clearance": _finite_or_none(result.min_clearance),
        "violation": float(result.violation),
        "solver": str(result.solver),
        "message": str(result.message),
    }


M = TypeVar("M", bound=BaseModel)


def public(model: type[M], meta: dict[str, Any], noun: str) -> M:
    """One stored record as its public schema; a record that does not fit the schema (written
    by an older version, edited by hand) is reported as corrupt (500 naming it), never as a bare
    serialisation error."""
    try:
        return model.model_validate(meta)
    except ValidationError as exc:
        raise CorruptData(f"{noun} {str(meta.get('id'))[:80]} is corrupt: its record does not "
                          f"match the schema ({exc.errors()[0].get('msg', 'invalid')})",
                          field="id") from None


def public_listing(model: type[M], listing: Listing) -> dict[str, Any]:
    """``{"items", "corrupt"}`` of a listing: a record that does not fit ``model`` moves to
    ``corrupt``, so one bad item can never make the whole list fail."""
    items: list[M] = []
    corrupt = list(listing.corrupt)
    for meta in listing.items:
        try:
            items.append(model.model_validate(meta))
        except ValidationError as exc:
            corrupt.append({"id": str(meta.get("id"))[:80], "error": "record does not match "
                            f"the schema ({exc.errors()[0].get('msg', 'invalid')})"})
    return {"items": items, "corrupt": corrupt}
