"""Prediction accuracy on held-out windows (paper section VI-A, Table I, Fig. 4).

* One-step: from every true state x_k of every window, predict x_{k+1}; RMSE per dimension.
  Heading errors are wrapped to (-pi, pi].
* RMSE_phys: over the 6 physical dimensions (phase entries excluded), i.e.
  sqrt(mean over dims of the per-dimension MSE); RMSE_pos over (px, py); RMSE_vel over
  (vx, vy). These reproduce Table I's columns (e.g. its RMSE Pos. is the RMS of X and Y).
* Rollout: from each window's first state, roll the model out for k = 1..H steps under the
  window's commands; RMSE_pos(k) and RMSE_phys(k) as above, with the standard deviation over
  windows of each window's own RMS error (Fig. 4's shaded band). Rollouts use at most
  ``max_rollout_windows`` windows, drawn uniformly with a fixed seed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.arrays import FloatArray
from service.koopman.dataset import WindowSet
from service.koopman.frames import wrap_angle
from service.koopman.models.base import DynamicsModel

PHYS: tuple[str, ...] = ("px", "py", "yaw", "vx", "vy", "wz")


def _errors(pred: FloatArray, true: FloatArray) -> FloatArray:
    e = pred[..., :6] - true[..., :6]
    e[..., 2] = wrap_angle(e[..., 2])
    return e


def evaluate(
    model: DynamicsModel,
    ws: WindowSet,
    horizon: int = 12,
    *,
    max_rollout_windows: int = 20_000,
    seed: int = 0,
) -> dict[str, Any]:
    """Metrics of ``model`` on the windows ``ws`` (see the module docstring)."""
    n = model.state_dim
    sq = np.zeros(6)
    count = 0
    for x, u in ws.iter_chunks(2048):
        x0 = x[:, :-1, :n].reshape(-1, n)
        pred = model.rollout(x0, u.reshape(-1, 1, 3))[:, 1]
        e = _errors(pred, x[:, 1:, :n].reshape(-1, n))
        sq += np.sum(e**2, axis=0)
        count += e.shape[0]
    mse = sq / max(count, 1)

    H = min(horizon, ws.window - 1)
    total = ws.n_windows
    select = None
    if total > max_rollout_windows:
        select = np.sort(
            np.random.default_rng(seed).choice(total, max_rollout_windows, replace=False)
        )
    pos_sq, phys_sq = [], []
    for x, u in ws.iter_chunks(2048, select=select):
        pred = model.rollout(x[:, 0, :n], u[:, :H])[:, 1:]
        e = _errors(pred, x[:, 1 : H + 1, :n])  # (w, H, 6)
        pos_sq.append(np.mean(e[..., :2] ** 2, axis=2))
        phys_sq.append(np.mean(e**2, axis=2))
    pos = np.concatenate(pos_sq)  # (W, H) per-window mean square
    phys = np.concatenate(phys_sq)

    def rms(v: FloatArray) -> float:
        return float(np.sqrt(np.mean(v)))

    return {
        "rmse": {name: float(np.sqrt(mse[i])) for i, name in enumerate(PHYS)},
        "rmse_phys": rms(mse),
        "rmse_pos": rms(mse[:2]),
        "rmse_vel": rms(mse[3:5]),
        "transitions": count,
        "rollout_windows": int(pos.shape[0]),
        "rollout_rmse_pos": np.sqrt(pos.mean(0)).tolist(),
        "rollout_rmse_phys": np.sqrt(phys.mean(0)).tolist(),
        "rollout_rmse_pos_std": np.sqrt(pos).std(0).tolist(),
        "rollout_rmse_phys_std": np.sqrt(phys).std(0).tolist(),
    }


def rollout_score(
    model: DynamicsModel, ws: WindowSet, horizon: int = 12, *, max_windows: int = 2000,
    seed: int = 0,
) -> float:
    """Mean over k = 1..H of the rollout RMSE_phys on (a sample of) ``ws``: one number that
    says how well a candidate model predicts over the horizon the MPC uses."""
    n = model.state_dim
    H = min(horizon, ws.window - 1)
    select = None
    if ws.n_windows > max_windows:
        select = np.sort(np.random.default_rng(seed).choice(ws.n_windows, max_windows,
                                                            replace=False))
    total, count = 0.0, 0
    for x, u in ws.iter_chunks(2048, select=select):
        pred = model.rollout(x[:, 0, :n], u[:, :H])[:, 1:]
        e = _errors(pred, x[:, 1 : H + 1, :n])
        sq = np.mean(e**2, axis=(0, 2)) * e.shape[0]
        total = total + sq
        count += e.shape[0]
    if count == 0:
        return float("inf")
    value = float(np.mean(np.sqrt(np.asarray(total) / count)))
    return value if np.isfinite(value) else float("inf")
