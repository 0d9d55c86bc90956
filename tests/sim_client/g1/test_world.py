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
from sim_client.g1.world import (
    _cover,
    _cover_fitted,
    _sway,
    _walk,
    build_model,
    wall_contacts,
    wall_geoms,
)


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
def test_measured_footprints_match_the_constants(assets_dir: Path) -> None:
    """One short walk, both covers: the 3 equal circles of before issue 13 (with the gait sway
    in the radius) and the 5 fitted circles of ``g1_measured`` (geometry only), to 1 cm."""
    pts, pelvis = _walk(assets_dir, 2.0, 0.5, 1.0)
    lon, lat = _sway(pelvis)
    assert abs(max(lon, lat) - C.G1_GAIT_SWAY) <= 0.005
    centres, radius = _cover(pts, 3)
    got = np.array([(x, 0.0, radius + max(lon, lat)) for x, _ in centres])
    assert np.abs(got - np.array(C.G1_MEASURED_FOOTPRINT_K3)).max() <= 0.01
    cx, radii = _cover_fitted(pts, 5)
    got = np.c_[cx, np.zeros(5), radii]
    assert np.abs(got - np.array(C.G1_MEASURED_FOOTPRINT)).max() <= 0.01
    # a cover by construction: every body point lies in some circle (its own slice's)
    d = np.hypot(pts[:, None, 0] - cx[None], pts[:, None, 1]) - radii[None]
    assert d.min(axis=1).max() <= 1e-9
    assert pts[:, 0].max() > 0.3  # the hands are far ahead: the paper's 0.2 m circle misses them
