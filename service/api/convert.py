"""Request bodies -> core objects (and back) for the MPC, plan and session routes.

Shared by ``routes/{mpc,plan,sessions}.py`` so that every route validates obstacles, checks the
configured caps and renders an ``MPCResult`` the same way, with the same field names in errors.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from models_store import ObjectNotFound, Store
from service.api.model_cache import ModelCache
from service.api.schemas import (
    BoxObstacle,
    CircleObstacle,
    FootprintCircleBody,
    ObstacleBody,
    PolygonObstacle,
    RobotState,
)
from service.arrays import FloatArray
from service.core.config import Settings
from service.errors import InvalidInput, NotFound, SolverError
from service.geometry import Box, Circle, Obstacle, Polygon, Segment, validate
from service.koopman.models import DynamicsModel
from service.mpc.problem import FootprintCircle, MPCResult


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
    return tuple(out)


def footprint(bodies: Sequence[FootprintCircleBody], settings: Settings
              ) -> tuple[FootprintCircle, ...]:
    """Footprint circles as ``service.mpc.problem.FootprintCircle`` (body frame)."""
    if len(bodies) > settings.max_footprint_circles:
        raise InvalidInput(
            f"{len(bodies)} footprint circles exceed the cap of {settings.max_footprint_circles}",
            field="footprint",
        )
    return tuple(FootprintCircle((b.offset[0], b.offset[1]), b.radius) for b in bodies)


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
