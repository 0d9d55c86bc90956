"""MPC sessions: create (plans once), step with the robot's state, inspect, delete."""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter, Response, status
from fastapi.concurrency import run_in_threadpool

from service.api import convert
from service.api.deps import ModelCacheDep, SessionsDep, SettingsDep, StoreDep
from service.api.routing import JSONRoute
from service.api.schemas import (
    ErrorBody,
    SessionBody,
    SessionCreated,
    SessionPublic,
    StepBody,
    StepOut,
)
from service.errors import InvalidInput
from service.sessions import Session, SessionConfig

router = APIRouter(prefix="/v1/sessions", tags=["sessions"], route_class=JSONRoute)

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorBody, "description": "unknown (or expired) session, or unknown model"},
    422: {"model": ErrorBody, "description": "bad input or no path; `field` names it"},
}


def _public(s: Session, idle_s: float) -> SessionPublic:
    wps = None if s.waypoints is None else s.waypoints.tolist()
    return SessionPublic(
        id=s.id, model_id=s.config.model_id, goal=list(s.config.goal), waypoints=wps,
        given_path=s.config.path is not None,
        steps=s.steps, goal_reached=s.goal_reached, last_command=s.last_command.tolist(),
        idle_timeout_s=idle_s,
    )


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=SessionCreated,
    responses={**_ERRORS, 429: {"model": ErrorBody, "description": "too many sessions"}},
)
def create_session(
    body: SessionBody,
    store: StoreDep,
    cache: ModelCacheDep,
    sessions: SessionsDep,
    settings: SettingsDep,
) -> SessionCreated:
    """Open a session; plans with A* now from ``start``, or from the first stepped state, or
    follows the client's ``path`` (no planning). ``footprint``, ``u_min`` and ``u_max`` left
    out come from the model's robot profile (g1 unless the model was fitted with another), so a
    robot that sends none still gets its own footprint, not a guess."""
    convert.check_horizon(body.horizon, settings)
    path = None
    if body.path is not None:
        for name in ("goal", "start"):
            if getattr(body, name) is not None:
                raise InvalidInput(f"give either `path` or `{name}`: with a path the goal is "
                                   "its last point and the robot starts where it is",
                                   field=name)
        wps = convert.check_reference(body.path, settings, field="path")
        if float(np.sum(np.linalg.norm(np.diff(wps, axis=0), axis=1))) <= 1e-9:
            raise InvalidInput("path has zero length", field="path")
        path = tuple((float(x), float(y)) for x, y in wps)
        goal = path[-1]
    else:
        for name in ("bounds", "goal"):
            if getattr(body, name) is None:
                raise InvalidInput(f"{name} is required unless a `path` is given", field=name)
        assert body.goal is not None
        goal = (body.goal[0], body.goal[1])
    fp, u_min, u_max = convert.controller_defaults(
        body.footprint, body.u_min, body.u_max,
        lambda: convert.model_profile(store, cache, body.model_id), settings)
    bounds = None if body.bounds is None else (
        body.bounds[0], body.bounds[1], body.bounds[2], body.bounds[3])
    config = SessionConfig(
        model_id=body.model_id,
        model=convert.load_model(store, cache, body.model_id),
        bounds=bounds,
        goal=goal,
        path=path,
        obstacles=convert.obstacles(body.obstacles, settings),
        footprint=fp,
        u_min=(float(u_min[0]), float(u_min[1]), float(u_min[2])),
        u_max=(float(u_max[0]), float(u_max[1]), float(u_max[2])),
        horizon=body.horizon,
        speed=body.speed,
        cbf_gamma=body.cbf_gamma,
        substeps=body.substeps,
        solver=body.solver,
        margin=body.margin,
        weight_yaw=body.weight_yaw,
        slow_distance=body.slow_distance,
        slow_floor=(body.slow_floor[0], body.slow_floor[1], body.slow_floor[2]),
        clearance=body.clearance,
        resolution=body.resolution or settings.plan_resolution,
        goal_tolerance=body.goal_tolerance,
        time_budget_s=settings.mpc_time_budget_s,
    )
    convert.check_mpc_size(body.horizon, len(config.footprint), len(config.obstacles), settings)
    start = None if body.start is None else (body.start[0], body.start[1])
    s = sessions.create(config, start)
    return SessionCreated(id=s.id, waypoints=None if s.waypoints is None else s.waypoints.tolist())


@router.post("/{session_id}/step", response_model=StepOut, responses={
    **_ERRORS, 409: {"model": ErrorBody, "description": "cluster mode: other requests kept "
                     "stepping this session at the same time (docs/scaling.md)"}})
async def step_session(session_id: str, body: StepBody, sessions: SessionsDep) -> StepOut:
    """One control tick: the robot's current state in, the MPC answer (+ ``goal_reached``) out."""
    state = convert.state_vector(body.state)
    # a bounded QP step is solved in a solver process (or here, on the loop, without one);
    # planning, IPOPT, an expensive step or Redis go to a worker thread
    r = await sessions.step_async(session_id, state)
    if r is None:
        r = await run_in_threadpool(sessions.step, session_id, state)
    return StepOut.model_validate({
        **convert.mpc_result(r.result),
        "goal_reached": r.goal_reached,
        "distance_to_goal": r.distance_to_goal,
        "waypoints": r.waypoints.tolist(),
        "path_remaining": r.path_remaining,
    })


@router.get("/{session_id}", response_model=SessionPublic, responses=_ERRORS)
def get_session(session_id: str, sessions: SessionsDep) -> SessionPublic:
    return _public(sessions.get(session_id), sessions.idle_s)


@router.delete("/{session_id}", status_code=status.HTTP_204_NO_CONTENT, responses=_ERRORS)
def delete_session(session_id: str, sessions: SessionsDep) -> Response:
    sessions.delete(session_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
