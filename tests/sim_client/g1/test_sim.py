"""The policy walks, and the simulation is deterministic."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim_client.data.collect import CollectConfig, simulate_batch
from sim_client.g1 import constants as C
from sim_client.g1.sim import G1BatchSim

pytestmark = pytest.mark.sim


def test_policy_walks_forward(assets_dir: Path) -> None:
    """5 s at vx = 0.5 m/s moves the robot more than 1.5 m forward without a fall."""
    sim = G1BatchSim(1, assets_dir)
    sim.reset(0)
    cmd = np.array([[0.5, 0.0, 0.0]])
    fallen = False
    for _ in range(round(5.0 / C.POLICY_DT)):
        sim.step(cmd)
        r = sim.readout()
        fallen |= bool(r.fallen[0])
    assert not fallen
    assert r.px[0] > 1.5
    assert abs(r.py[0]) < 0.5 and r.height[0] > 0.6
    assert 0.35 < r.vx[0] < 0.65  # tracking the command in the heading frame


def test_same_seed_same_trajectory(assets_dir: Path) -> None:
    cfg = CollectConfig(trajectories=2, duration_s=2.0, seed=11, settle_s=0.2)
    a = simulate_batch([0, 1], cfg, assets_dir)
    b = simulate_batch([0, 1], cfg, assets_dir)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.rows, y.rows)
        assert x.meta == y.meta
    other = CollectConfig(trajectories=2, duration_s=2.0, seed=12, settle_s=0.2)
    c = simulate_batch([0, 1], other, assets_dir)
    assert not np.array_equal(a[0].rows, c[0].rows)
    assert not np.array_equal(a[0].rows[:, 7:10], a[1].rows[:, 7:10])  # per-index commands
