"""One MPC solve: ``POST /v1/mpc`` (stateless; see sessions for the per-tick variant)."""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter

from service.api import convert
from service.api.deps import ModelCacheDep, SettingsDep, StoreDep
from service.api.routing import JSONRoute
from service.api.schemas import ErrorBody, MPCBody, MPCOut
from service.errors import InvalidInput
from service.mpc.problem import MPCRequest
from service.sessions import run_mpc

router = APIRouter(prefix="/v1", tags=["mpc"], route_class=JSONRoute)

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorBody, "description": "unknown `model_id`"},
    422: {"model": ErrorBody, "description": "bad input; `field` names it"},
    503: {"model": ErrorBody, "description": "the solver failed without a safe answer"},
}


@router.post("/mpc", response_model=MPCOut, responses=_ERRORS)
def mpc(body: MPCBody, store: StoreDep, cache: ModelCacheDep, settings: SettingsDep) -> MPCOut:
    """Commands for the next ``horizon`` steps tracking ``reference`` around ``obstacles``.

    An infeasible problem is still HTTP 200: ``status`` is ``relaxed`` (slacks, see
    ``violation``) or ``infeasible`` (a stop command). ``footprint``, ``u_min`` and ``u_max``
    left out come from the model's robot profile (g1 unless the model was fitted with another).
    """
    convert.check_horizon(body.horizon, settings)
    fp, u_min, u_max = convert.controller_defaults(
        body.footprint, body.u_min, body.u_max,
        lambda: convert.model_profile(store, cache, body.model_id), settings)
    kwargs: dict[str, Any] = {
        "model": convert.load_model(store, cache, body.model_id),
        "state": convert.state_vector(body.state),
        "reference": convert.check_reference(body.reference, settings),
        "obstacles": convert.obstacles(body.obstacles, settings),
        "footprint": fp,
        "u_min": u_min,
        "u_max": u_max,
        "horizon": body.horizon,
        "speed": body.speed,
        "cbf_gamma": body.cbf_gamma,
        "substeps": body.substeps,
        "solver": body.solver,
        "last_command": np.asarray(body.last_command, dtype=np.float64),
        "margin": body.margin,
        "weight_yaw": body.weight_yaw,
        "slow_distance": body.slow_distance,
        "slow_floor": (body.slow_floor[0], body.slow_floor[1], body.slow_floor[2]),
        "time_budget_s": settings.mpc_time_budget_s,
    }
    convert.check_mpc_size(body.horizon, len(kwargs["footprint"]), len(kwargs["obstacles"]),
                           settings)
    if body.warm_start is not None:
        if len(body.warm_start) != body.horizon:
            raise InvalidInput(f"warm_start needs {body.horizon} commands (the horizon), got "
                               f"{len(body.warm_start)}", field="warm_start")
        kwargs["warm_start"] = np.asarray(body.warm_start, dtype=np.float64)
    return MPCOut.model_validate(convert.mpc_result(run_mpc(MPCRequest(**kwargs))))
