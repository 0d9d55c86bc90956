"""Fitted models: list, inspect (A, B, eigenvalues), download, delete, predict."""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter, Response, status

from service.api import convert
from service.api.deps import ModelCacheDep, StoreDep
from service.api.routing import JSONRoute
from service.api.schemas import (
    ErrorBody,
    ModelList,
    ModelPublic,
    ModelSummary,
    PredictBody,
    PredictOut,
)
from service.errors import InvalidInput
from service.koopman.fitting import predict_world

router = APIRouter(prefix="/v1/models", tags=["models"], route_class=JSONRoute)

_ERRORS: dict[int | str, dict[str, Any]] = {404: {"model": ErrorBody}, 422: {"model": ErrorBody}}


@router.get("", response_model=ModelList)
def list_models(store: StoreDep) -> ModelList:
    """All models, oldest first, without their matrices (fetch one model for A and B)."""
    listing = convert.listing_with_robot(store.list_models())
    return ModelList.model_validate(convert.public_listing(ModelSummary, listing))


@router.get("/{model_id}", response_model=ModelPublic, responses=_ERRORS)
def get_model(model_id: str, store: StoreDep) -> ModelPublic:
    """One model with A, B and eigenvalues before/after clipping (null for kinds without), and
    its robot profile (``robot``; g1 for a model fitted before profiles existed)."""
    meta = convert.with_robot(store.get_model_meta(model_id))
    return convert.public(ModelPublic, {**meta, **store.load_model_matrices(model_id)}, "model")


@router.get(
    "/{model_id}/download",
    response_class=Response,
    responses={200: {"content": {"application/octet-stream": {}}}, **_ERRORS},
)
def download_model(model_id: str, store: StoreDep) -> Response:
    """The model's arrays as an ``.npz`` (``numpy.load(f, allow_pickle=False)``)."""
    data = store.model_npz_bytes(model_id)
    return Response(
        content=data,
        media_type="application/octet-stream",
        headers={"Content-Disposition": f'attachment; filename="{model_id}.npz"'},
    )


@router.delete("/{model_id}", status_code=status.HTTP_204_NO_CONTENT, responses=_ERRORS)
def delete_model(model_id: str, store: StoreDep, cache: ModelCacheDep) -> Response:
    store.delete_model(model_id)
    cache.evict(model_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post("/{model_id}/predict", response_model=PredictOut, responses=_ERRORS)
def predict(model_id: str, body: PredictBody, store: StoreDep, cache: ModelCacheDep) -> PredictOut:
    """Roll the model out from ``state`` under ``commands`` (one per model step ``dt``)."""
    meta = store.get_model_meta(model_id)
    model = cache.get(store, model_id)
    out = predict_world(model, convert.state_vector(body.state),
                        np.asarray(body.commands, dtype=np.float64))
    states = np.asarray(out["states"], dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(states).all(axis=1))
    if bad.size:
        # Finite but huge inputs can overflow (a 1e300 command times a gain); the schema
        # promises numbers, and null or inf would only move the failure to the client.
        raise InvalidInput(
            f"the rollout overflowed at step {int(bad[0])}: state or commands too large for "
            "this model (values must stay far below 1e300)",
            field="state" if bad[0] == 0 else "commands",
        )
    phase = out["phase"]
    rows = []
    for i, row in enumerate(states):
        ph = None if phase is None else float(phase[i])
        rows.append(
            {
                **dict(zip(("px", "py", "yaw", "vx", "vy", "wz"), map(float, row), strict=True)),
                "phase": ph if ph is not None and np.isfinite(ph) else None,
            }
        )
    return PredictOut.model_validate({"model_id": model_id, "dt": meta["dt"], "states": rows})
