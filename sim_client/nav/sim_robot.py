"""The simulated G1 as the navigation loop's robot: :class:`SimRobot`.

It is the loop's :class:`~sim_client.nav.loop.StateSource` and
:class:`~sim_client.nav.loop.CommandSink` at once, over the G1 in MuJoCo standing in a
scenario's physical walls (:func:`sim_client.g1.world.build_model`).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from sim_client.g1 import constants as C
from sim_client.g1.sim import G1BatchSim
from sim_client.g1.world import build_model, wall_contacts, wall_geoms
from sim_client.nav.loop import Command, RobotState
from sim_client.nav.scenarios import Scenario, violation_depth


class SimRobot:
    """The G1 in a scenario's walls: a :class:`StateSource` and :class:`CommandSink` at once.

    Records one row per 50 Hz policy tick (state, command, violation depth, wall contacts) in
    :attr:`rows`. ``t`` counts from the end of the settle (the robot starts from the default
    pose slightly above the floor and is left ``settle_s`` with zero command to land).
    """

    def __init__(self, scenario: Scenario, start: tuple[float, float, float], seed: int = 0,
                 assets_dir: str | os.PathLike[str] | None = None, settle_s: float = 1.0
                 ) -> None:
        model = build_model(scenario.obstacles, assets_dir, scenario.wall_height)
        self.sim = G1BatchSim(1, assets_dir, model=model, init_noise=0.02)
        self.walls = wall_geoms(model)
        self.scenario = scenario
        self.sim.reset(0, seed, *start)
        self._t0 = 0
        for _ in range(round(settle_s / C.POLICY_DT)):
            self.sim.step(np.zeros((1, 3)))
        self._t0 = int(self.sim.steps[0])
        self.rows: list[dict[str, Any]] = []

    def _t(self) -> float:
        return float((int(self.sim.steps[0]) - self._t0) * C.SIM_DT)

    def read(self) -> RobotState:
        r = self.sim.readout()
        return RobotState(t=self._t(), px=float(r.px[0]), py=float(r.py[0]),
                          yaw=float(r.yaw[0]), vx=float(r.vx[0]), vy=float(r.vy[0]),
                          wz=float(r.wz[0]), phase=float(r.phase[0]), fallen=bool(r.fallen[0]))

    def apply(self, command: Command, duration_s: float) -> None:
        """Hold ``command`` for ``duration_s`` (at least one tick); stops early on a fall."""
        cmd = np.asarray([command], dtype=float)
        sc = self.scenario
        for _ in range(max(1, round(duration_s / C.POLICY_DT))):
            self.sim.step(cmd)
            r = self.sim.readout()
            x, y, yaw = float(r.px[0]), float(r.py[0]), float(r.yaw[0])
            self.rows.append({
                "t": self._t(), "px": x, "py": y,
                "yaw": yaw, "vx": float(r.vx[0]), "vy": float(r.vy[0]), "wz": float(r.wz[0]),
                "cmd_vx": command[0], "cmd_vy": command[1], "cmd_wz": command[2],
                "phase": float(r.phase[0]), "height": float(r.height[0]),
                "violation": violation_depth(sc.footprint, sc.obstacles, x, y, yaw),
                "contacts": wall_contacts(self.sim.model, self.sim.datas[0], self.walls),
                "fallen": int(bool(r.fallen[0])),
            })
            if r.fallen[0]:
                break
