"""The held-out constant-command trajectory (paper Fig. 5) and the models' rollouts from its
start through the service; shared by the prediction benchmark and the demo.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim_client.client import ServiceClient
from sim_client.g1 import constants as C
from sim_client.g1.sim import G1BatchSim


@dataclass(frozen=True)
class ConstantCommand:
    """The held-out constant-command trajectory (Fig. 5): command held for ``duration_s``
    after ``settle_s`` of zero command; ``seed`` draws the initial joint noise."""

    vx: float = 0.5
    vy: float = 0.0
    wz: float = 0.4
    duration_s: float = 7.0
    settle_s: float = 1.0
    seed: int = 1_000_003


def simulate_constant(
    cc: ConstantCommand, assets: str | os.PathLike[str] | None = None
) -> dict[str, Any]:
    """One G1 trajectory under a constant command, logged at 50 Hz from the command's start.

    Same protocol as the dataset (reset at the origin facing +x, ``settle_s`` of zero command,
    then the command), one robot, a seed the collection never uses for its own draws.
    """
    sim = G1BatchSim(1, assets, init_noise=0.02)
    sim.reset(0, np.random.SeedSequence(cc.seed))
    settle = round(cc.settle_s / C.POLICY_DT)
    rows = round(cc.duration_s / C.POLICY_DT) + 1
    cmd = np.array([[cc.vx, cc.vy, cc.wz]])
    keys = ("t", "px", "py", "yaw", "vx", "vy", "wz", "phase")
    out: dict[str, list[float]] = {k: [] for k in keys}
    fell = False
    for k in range(settle + rows):
        r = sim.readout()
        fell = fell or bool(r.fallen[0])
        if k >= settle:
            for key in keys:
                out[key].append(float(getattr(r, key)[0]))
        if k < settle + rows - 1:
            sim.step(np.zeros((1, 3)) if k < settle else cmd)
    out["yaw"] = np.unwrap(out["yaw"]).tolist()
    return {**out, "fell": fell}


def constant_rollouts(
    client: ServiceClient,
    truth: dict[str, Any],
    cc: ConstantCommand,
    models: dict[str, str],
    dt: float,
    horizon: int = 12,
) -> dict[str, Any]:
    """Roll every model in ``models`` (label -> id) out from the truth's first state.

    Returns the predicted states per model and the position error against the truth at every
    model step (the truth sampled every ``dt``).
    """
    stride = round(dt / (truth["t"][1] - truth["t"][0]))
    steps = min(horizon, (len(truth["t"]) - 1) // stride)
    state = {k: truth[k][0] for k in ("px", "py", "yaw", "vx", "vy", "wz", "phase")}
    commands = [[cc.vx, cc.vy, cc.wz]] * steps
    idx = [i * stride for i in range(steps + 1)]
    tx, ty = np.array(truth["px"])[idx], np.array(truth["py"])[idx]
    result: dict[str, Any] = {"steps": steps, "stride": stride, "models": {}}
    for label, mid in models.items():
        states = client.predict(mid, state, commands)
        px = np.array([s["px"] for s in states])
        py = np.array([s["py"] for s in states])
        err = np.hypot(px - tx, py - ty)
        result["models"][label] = {
            "model_id": mid,
            "px": px.tolist(),
            "py": py.tolist(),
            "yaw": [s["yaw"] for s in states],
            "pos_error": err.tolist(),
        }
    return result
