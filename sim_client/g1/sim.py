"""The Unitree G1 in MuJoCo driven by its pretrained policy, N robots at once (section V-A).

Exactly as ``../shared/g1/README.md`` describes: 500 Hz physics from ``scene.xml``, the policy at
50 Hz (every ``DECIMATION`` = 10 physics steps), the PD law
``tau = kp * (q_target - q) - kd * dq`` at every physics step with
``q_target = 0.25 * action + default``, the 47-float observation, the gait clock
``phase = (t mod 0.8) / 0.8`` from simulated time and the LSTM state zeroed at every reset.

Batching: one ``MjModel``, one ``MjData`` per robot, and one :class:`~sim_client.g1.policy.
BatchedPolicy` call per policy tick for all robots.

PD in the engine: the upstream deploy script writes ``ctrl = tau`` before each ``mj_step``; we
instead turn each ``motor`` actuator into an affine ``general`` actuator with gain ``kp`` and bias
``[0, -kp, -kd]``, so MuJoCo computes ``kp * ctrl - kp * q - kd * dq`` from the same state at the
same point of every physics step, with ``ctrl = q_target``. That is the README's law (the default
Euler integrator does not treat actuator damping implicitly, so the integration is the same too)
and lets ``mj_step(nstep=10)`` run the 10 substeps in C. ``pd="python"`` keeps the upstream form
(torque computed in Python every physics step); a test checks both agree.

Read-out per policy tick (:class:`Readout`):
    px, py: pelvis position, world frame; yaw: heading from the base quaternion.
    vx, vy: base linear velocity in the *heading* frame (world velocity rotated by -yaw about z),
        not the full (tilted) body frame: the planar model of section IV-A lives in the ground
        plane, and the heading frame keeps pitch/roll wobble of the pelvis out of vx, vy.
    wz: yaw rate, the world-z component of the base angular velocity.
    phase: gait clock in [0, 1) at this tick (the value the observation uses).
    height: pelvis height; fallen: height < FALL_HEIGHT or tilt > FALL_TILT (constants).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from sim_client.g1 import constants as C
from sim_client.g1.assets import resolve_dir
from sim_client.g1.policy import BatchedPolicy

PdMode = Literal["engine", "python"]


def projected_gravity(quat: np.ndarray) -> np.ndarray:
    """Gravity direction in the body frame from (N, 4) quaternions (w, x, y, z), as the README."""
    w, x, y, z = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    return np.stack(
        [2.0 * (-z * x + w * y), -2.0 * (z * y + w * x), 1.0 - 2.0 * (w * w + z * z)], axis=1
    )


def quat_yaw(quat: np.ndarray) -> np.ndarray:
    """Heading angle (rotation about world z, ZYX convention) from (N, 4) quaternions (w,x,y,z)."""
    w, x, y, z = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def phase_of_steps(steps: np.ndarray | int) -> np.ndarray:
    """Gait phase (t mod 0.8) / 0.8 from the integer physics-step counter (exact, < 1)."""
    return (np.asarray(steps) % C.PHASE_PERIOD_STEPS) / C.PHASE_PERIOD_STEPS


def build_observation(
    qpos: np.ndarray,
    qvel: np.ndarray,
    command: np.ndarray,
    last_action: np.ndarray,
    phase: np.ndarray,
) -> np.ndarray:
    """The policy's 47-float observation for N robots (README order), as float32.

    Args:
        qpos: (N, 19); qvel: (N, 18); command: (N, 3) body-frame [vx, vy, wz];
        last_action: (N, 12) previous raw policy output; phase: (N,) in [0, 1).
    """
    n = qpos.shape[0]
    obs = np.empty((n, C.NUM_OBS), dtype=np.float64)
    s = C.OBS_SLICES
    obs[:, s["ang_vel"]] = qvel[:, 3:6] * C.ANG_VEL_SCALE
    obs[:, s["gravity"]] = projected_gravity(qpos[:, 3:7])
    obs[:, s["command"]] = command * C.CMD_SCALE
    obs[:, s["dof_pos"]] = (qpos[:, 7:] - C.DEFAULT_ANGLES) * C.DOF_POS_SCALE
    obs[:, s["dof_vel"]] = qvel[:, 6:] * C.DOF_VEL_SCALE
    obs[:, s["last_action"]] = last_action
    ang = 2.0 * np.pi * phase
    obs[:, s["phase"]] = np.stack([np.sin(ang), np.cos(ang)], axis=1)
    # The policy was trained on float32 observations; rounding here keeps us on its inputs.
    return obs.astype(np.float32)


@dataclass(frozen=True)
class Readout:
    """Per-robot planar state at one policy tick (arrays of shape (N,)); see the module doc."""

    t: np.ndarray
    px: np.ndarray
    py: np.ndarray
    yaw: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    wz: np.ndarray
    phase: np.ndarray
    height: np.ndarray
    fallen: np.ndarray


def load_model(assets_dir: str | os.PathLike[str] | None = None, pd: PdMode = "engine"):
    """The G1 ``MjModel`` from ``scene.xml``, with the actuators set up for ``pd``."""
    import mujoco

    path = Path(resolve_dir(assets_dir)) / C.SCENE_XML
    return configure_model(mujoco.MjModel.from_xml_path(str(path)), pd)


def configure_model(model, pd: PdMode = "engine"):
    """Check the actuator order and set the timestep and actuators of a compiled G1 model for
    ``pd`` (the scene may hold extra geoms, e.g. the walls of ``sim_client.g1.world``)."""
    import mujoco

    if abs(model.opt.timestep - C.SIM_DT) > 1e-12:
        model.opt.timestep = C.SIM_DT
    names = tuple(
        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, int(model.actuator_trnid[i, 0]))
        for i in range(model.nu)
    )
    if names != C.JOINT_NAMES:
        raise ValueError(f"actuator joints {names} differ from constants.JOINT_NAMES")
    if pd == "engine":
        model.actuator_gaintype[:] = mujoco.mjtGain.mjGAIN_FIXED
        model.actuator_biastype[:] = mujoco.mjtBias.mjBIAS_AFFINE
        model.actuator_gainprm[:, :] = 0.0
        model.actuator_biasprm[:, :] = 0.0
        model.actuator_gainprm[:, 0] = C.KP
        model.actuator_biasprm[:, 1] = -C.KP
        model.actuator_biasprm[:, 2] = -C.KD
        model.actuator_ctrllimited[:] = 0
    return model


class G1BatchSim:
    """N G1 robots, each with its own ``MjData``, sharing one model and one batched policy.

    Typical use (section V-B data collection)::

        sim = G1BatchSim(n=8)
        sim.reset_all(seeds)
        for k in range(ticks):
            r = sim.readout()          # state at tick k
            sim.step(commands[:, k])   # obs -> policy -> 10 physics steps
    """

    def __init__(
        self,
        n: int,
        assets_dir: str | os.PathLike[str] | None = None,
        *,
        pd: PdMode = "engine",
        policy: BatchedPolicy | None = None,
        init_noise: float = 0.0,
        model=None,
    ) -> None:
        """Args:
        n: number of robots.
        assets_dir: the G1 assets (resolved as in :func:`sim_client.g1.assets.resolve_dir`).
        pd: "engine" (PD in MuJoCo's actuators) or "python" (torque written every step).
        policy: a preloaded policy (its state is resized to n), else loaded from the assets.
        init_noise: half-width of the uniform noise (rad) on the initial joint angles.
        model: a G1 ``MjModel`` already set up by :func:`configure_model` for ``pd`` (e.g. a
            scene with walls); default the assets' ``scene.xml``.
        """
        import mujoco

        self._mj = mujoco
        d = resolve_dir(assets_dir)
        self.model = model if model is not None else load_model(d, pd)
        self.pd: PdMode = pd
        self.datas = [mujoco.MjData(self.model) for _ in range(n)]
        self.policy = policy or BatchedPolicy.from_file(d / C.POLICY_FILE, n)
        self.policy.reset(n=n)
        self.init_noise = float(init_noise)
        self.steps = np.zeros(n, dtype=np.int64)
        self.last_action = np.zeros((n, C.NUM_ACTIONS))
        self.active = np.ones(n, dtype=bool)

    @property
    def n(self) -> int:
        return len(self.datas)

    def reset(
        self,
        i: int,
        seed: int | np.random.SeedSequence = 0,
        x: float = 0.0,
        y: float = 0.0,
        yaw: float = 0.0,
    ) -> None:
        """Place robot ``i`` standing at (x, y) facing ``yaw``; zero its clock and LSTM state.

        The joints start at the default pose plus ``U(-init_noise, init_noise)`` drawn from
        ``seed``; the pelvis at the MJCF's initial height; all velocities zero.
        """
        mj = self._mj
        d = self.datas[i]
        mj.mj_resetData(self.model, d)
        d.qpos[0:3] = (x, y, C.INITIAL_PELVIS_HEIGHT)
        d.qpos[3:7] = (np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0))
        q = C.DEFAULT_ANGLES.copy()
        if self.init_noise > 0.0:
            rng = np.random.default_rng(seed)
            q += rng.uniform(-self.init_noise, self.init_noise, size=q.shape)
        d.qpos[7:] = q
        d.ctrl[:] = 0.0
        mj.mj_forward(self.model, d)
        self.steps[i] = 0
        self.last_action[i] = 0.0
        self.policy.reset(rows=slice(i, i + 1))
        self.active[i] = True

    def reset_all(self, seeds: list[int] | None = None) -> None:
        """Reset every robot at the origin facing +x (``seeds[i]`` for the joint noise)."""
        for i in range(self.n):
            self.reset(i, 0 if seeds is None else seeds[i])

    def _qpos_qvel(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.stack([d.qpos for d in self.datas]), np.stack([d.qvel for d in self.datas]))

    def readout(self) -> Readout:
        """The planar state of every robot now (see the module docstring for the frames)."""
        qpos, qvel = self._qpos_qvel()
        quat = qpos[:, 3:7]
        yaw = quat_yaw(quat)
        cy, sy = np.cos(yaw), np.sin(yaw)
        vxw, vyw = qvel[:, 0], qvel[:, 1]  # free-joint linear velocity is in the world frame
        w, x, y, z = quat.T
        # Third row of the body->world rotation times the body-frame angular velocity.
        wz = (
            2.0 * (x * z - w * y) * qvel[:, 3]
            + 2.0 * (y * z + w * x) * qvel[:, 4]
            + (1.0 - 2.0 * (x * x + y * y)) * qvel[:, 5]
        )
        height = qpos[:, 2]
        gz = projected_gravity(quat)[:, 2]
        fallen = (height < C.FALL_HEIGHT) | (gz > -np.cos(C.FALL_TILT))
        return Readout(
            t=self.steps * C.SIM_DT,
            px=qpos[:, 0].copy(),
            py=qpos[:, 1].copy(),
            yaw=yaw,
            vx=cy * vxw + sy * vyw,
            vy=-sy * vxw + cy * vyw,
            wz=wz,
            phase=phase_of_steps(self.steps),
            height=height.copy(),
            fallen=fallen,
        )

    def observation(self, command: np.ndarray) -> np.ndarray:
        """The (N, 47) observation for body-frame commands (N, 3) at the current tick."""
        qpos, qvel = self._qpos_qvel()
        return build_observation(
            qpos,
            qvel,
            np.asarray(command, dtype=np.float64),
            self.last_action,
            phase_of_steps(self.steps),
        )

    def step(self, command: np.ndarray) -> None:
        """One policy tick: observe, run the policy for all robots, then 10 physics steps.

        Robots with ``active[i] == False`` (ended episodes) are not stepped; they still go
        through the batched policy so the batch shape, and hence the floating-point path of
        every other robot, does not depend on which robots have stopped.
        """
        obs = self.observation(command)
        action = self.policy(obs)
        self.last_action = action
        target = action * C.ACTION_SCALE + C.DEFAULT_ANGLES
        mj, m = self._mj, self.model
        for i, d in enumerate(self.datas):
            if not self.active[i]:
                continue
            if self.pd == "engine":
                d.ctrl[:] = target[i]
                mj.mj_step(m, d, nstep=C.DECIMATION)
            else:
                for _ in range(C.DECIMATION):
                    d.ctrl[:] = C.KP * (target[i] - d.qpos[7:]) - C.KD * d.qvel[6:]
                    mj.mj_step(m, d)
            self.steps[i] += C.DECIMATION
