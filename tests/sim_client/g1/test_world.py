"""The scenario's walls in MuJoCo and the robot's measured footprint (:mod:`sim_client.g1.world`).

Marked ``sim``: they skip without mujoco, torch or the G1 assets.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_client.g1 import constants as C
from sim_client.g1.sim import G1BatchSim
from sim_client.g1.world import build_model, measure_footprint, wall_contacts, wall_geoms


@pytest.mark.sim
def test_walls_are_physical_and_their_contacts_counted(assets_dir: Path) -> None:
    obstacles: list[dict[str, Any]] = [{"type": "box", "center": [0.25, 0.0], "size": [0.1, 1.0]},
                 {"type": "circle", "center": [3.0, 3.0], "radius": 0.2},
                 {"type": "segment", "a": [4.0, 0.0], "b": [4.0, 1.0]},
                 {"type": "polygon", "vertices": [[5, 0], [6, 0], [5.5, 1]]}]
    model = build_model(obstacles, assets_dir)
    walls = wall_geoms(model)
    assert walls.sum() == 4
    sim = G1BatchSim(1, assets_dir, model=model)
    sim.reset(0)
    seen = 0
    for _ in range(25):  # the hands (0.37 m ahead) are inside the box at x 0.2..0.3
        sim.step(np.zeros((1, 3)))
        seen += wall_contacts(model, sim.datas[0], walls)
    assert seen > 0


@pytest.mark.sim
def test_measured_footprint_matches_the_constant(assets_dir: Path) -> None:
    m = measure_footprint(assets_dir, k=3, walk_s=2.0)
    got = np.array(m["circles"])
    assert np.abs(got - np.array(C.G1_MEASURED_FOOTPRINT)).max() <= 0.01
    assert m["extent"][1] > 0.3  # the hands are far ahead: the paper's 0.2 m circle misses them
