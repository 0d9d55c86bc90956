"""The policy walks, the simulation is deterministic, and the stacked simulator (one
``mujoco.batch`` for all robots, the collector's) gives the per-``MjData`` one's numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim_client.data.collect import CollectConfig, simulate_batch
from sim_client.g1 import constants as C
from sim_client.g1.sim import (
    PHASE_FEATURES,
    G1BatchSim,
    G1StackedSim,
    phase_of_steps,
)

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


def test_stacked_sim_is_bit_identical_to_one_mjdata_per_robot(assets_dir: Path) -> None:
    """Same resets and commands: identical states, read-outs and observations at every tick,
    also after one robot stops (its row is then left out of the batch call) and one is reset
    mid-run."""
    n = 3
    a = G1BatchSim(n, assets_dir, init_noise=0.02)
    b = G1StackedSim(n, assets_dir, init_noise=0.02)
    for sim in (a, b):
        for i in range(n):
            sim.reset(i, np.random.SeedSequence(7, spawn_key=(i,)), x=0.1 * i, yaw=0.3 * i)
    rng = np.random.default_rng(0)
    for k in range(60):
        cmd = rng.uniform(-0.5, 0.5, size=(n, 3))
        if k == 20:
            a.active[1] = b.active[1] = False
        if k == 40:
            a.reset(2, 5, x=1.0)
            b.reset(2, 5, x=1.0)
        np.testing.assert_array_equal(b.fallen(), a.readout().fallen)
        np.testing.assert_array_equal(b.observation(cmd), a.observation(cmd))
        ra, rb = a.readout(), b.readout()
        for f in ra.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(rb, f), getattr(ra, f), err_msg=f)
        a.step(cmd)
        b.step(cmd)
        qa = np.stack([np.concatenate([d.qpos, d.qvel, d.ctrl]) for d in a.datas])
        np.testing.assert_array_equal(np.concatenate([b.qpos, b.qvel, b.ctrl], axis=1), qa)
        np.testing.assert_array_equal(b.steps, a.steps)
    np.testing.assert_array_equal(b.data(0).qpos, a.datas[0].qpos)


def test_phase_feature_table_is_the_direct_expression() -> None:
    steps = np.arange(0, 5 * C.PHASE_PERIOD_STEPS, C.DECIMATION)
    ang = 2.0 * np.pi * phase_of_steps(steps)
    direct = np.stack([np.sin(ang), np.cos(ang)], axis=1)
    looked_up = PHASE_FEATURES[(steps % C.PHASE_PERIOD_STEPS) // C.DECIMATION]
    np.testing.assert_array_equal(looked_up, direct)
