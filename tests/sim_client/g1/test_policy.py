"""The G1 policy and simulator internals against the README's definitions (section V-A)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim_client.g1 import constants as C
from sim_client.g1.policy import BatchedPolicy, load_torchscript
from sim_client.g1.sim import G1BatchSim, projected_gravity

pytestmark = pytest.mark.sim


def test_constants_match_the_deploy_config(assets_dir: Path) -> None:
    yaml = pytest.importorskip("yaml")
    cfg = yaml.safe_load((assets_dir / C.DEPLOY_CONFIG).read_text())
    np.testing.assert_array_equal(cfg["kps"], C.KP)
    np.testing.assert_array_equal(cfg["kds"], C.KD)
    np.testing.assert_array_equal(cfg["default_angles"], C.DEFAULT_ANGLES)
    np.testing.assert_array_equal(cfg["cmd_scale"], C.CMD_SCALE)
    assert cfg["simulation_dt"] == C.SIM_DT and cfg["control_decimation"] == C.DECIMATION
    assert cfg["action_scale"] == C.ACTION_SCALE and cfg["num_obs"] == C.NUM_OBS
    assert cfg["ang_vel_scale"] == C.ANG_VEL_SCALE and cfg["dof_vel_scale"] == C.DOF_VEL_SCALE
    assert cfg["dof_pos_scale"] == C.DOF_POS_SCALE and cfg["num_actions"] == C.NUM_ACTIONS


def test_batched_numpy_policy_matches_single_torchscript_calls(assets_dir: Path) -> None:
    import torch

    n, steps = 5, 30
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(steps, n, C.NUM_OBS)).astype(np.float32)
    singles = [load_torchscript(assets_dir / C.POLICY_FILE) for _ in range(n)]
    for p in singles:  # zero the stateful buffers, as at an episode start
        p.hidden_state.zero_()
        p.cell_state.zero_()
    batched = BatchedPolicy.from_state_dict(singles[0].state_dict(), n)
    with torch.no_grad():
        for k in range(steps):
            want = np.stack(
                [singles[i](torch.from_numpy(obs[k, i : i + 1])).numpy()[0] for i in range(n)]
            )
            got = batched(obs[k])
            np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)
    # The LSTM state is really carried: a reset changes the next output.
    before = batched(obs[0]).copy()
    batched.reset()
    assert not np.allclose(batched(obs[0]), before, atol=1e-4)


def test_observation_layout_and_upright_gravity(assets_dir: Path) -> None:
    np.testing.assert_allclose(projected_gravity(np.array([[1.0, 0, 0, 0]])), [[0, 0, -1]])
    sim = G1BatchSim(2, assets_dir)
    sim.reset_all()
    obs = sim.observation(np.array([[0.5, 0.1, 0.2], [0.0, 0.0, 0.0]]))
    assert obs.shape == (2, C.NUM_OBS) and obs.dtype == np.float32
    s = C.OBS_SLICES
    np.testing.assert_allclose(obs[0, s["command"]], [1.0, 0.2, 0.05], atol=1e-7)
    np.testing.assert_allclose(obs[:, s["dof_pos"]], 0.0, atol=1e-7)
    np.testing.assert_allclose(obs[:, s["phase"]], [[0.0, 1.0]] * 2, atol=1e-7)


def test_engine_pd_equals_python_pd(assets_dir: Path) -> None:
    """PD inside MuJoCo's actuators is the README's per-step torque law (module doc of sim)."""
    cmd = np.array([[0.5, 0.0, 0.3]])
    runs = {}
    for pd in ("engine", "python"):
        sim = G1BatchSim(1, assets_dir, pd=pd)
        sim.reset(0)
        for _ in range(50):  # 1 s
            sim.step(cmd)
        runs[pd] = np.concatenate([sim.datas[0].qpos, sim.datas[0].qvel])
    np.testing.assert_allclose(runs["engine"], runs["python"], atol=1e-6)


def test_reset_places_the_robot_and_clears_state(assets_dir: Path) -> None:
    sim = G1BatchSim(2, assets_dir)
    sim.reset_all()
    for _ in range(10):
        sim.step(np.array([[0.5, 0, 0], [0, 0, 0.5]]))
    sim.reset(1, seed=3, x=1.0, y=-2.0, yaw=2.5)
    r = sim.readout()
    assert (r.px[1], r.py[1]) == (1.0, -2.0)
    np.testing.assert_allclose(r.yaw[1], 2.5)
    assert r.t[1] == 0.0 and r.phase[1] == 0.0 and not r.fallen[1]
    assert np.all(sim.policy.h[1] == 0) and np.all(sim.last_action[1] == 0)
    assert np.any(sim.policy.h[0] != 0)  # the other robot keeps its state


def test_row_blocks_give_each_block_the_numbers_of_its_own_batch(assets_dir: Path) -> None:
    """A policy over 3 + 2 + 1 rows with row_blocks (3, 2, 1) returns, step after step, exactly
    what three separate policies of 3, 2 and 1 rows return (the collector's sim_batches)."""
    from sim_client.g1.policy import load_weights

    w = load_weights(assets_dir / C.POLICY_FILE)
    joined = BatchedPolicy.from_state_dict(w, 6)
    joined.row_blocks = (3, 2, 1)
    parts = [BatchedPolicy.from_state_dict(w, k) for k in (3, 2, 1)]
    rng = np.random.default_rng(2)
    for _ in range(5):
        obs = rng.normal(size=(6, C.NUM_OBS)).astype(np.float32)
        out = joined(obs)
        sep = np.concatenate([parts[0](obs[:3]), parts[1](obs[3:5]), parts[2](obs[5:])])
        np.testing.assert_array_equal(out, sep)
    np.testing.assert_array_equal(joined.h, np.concatenate([p.h for p in parts]))
