"""The Unitree G1 in MuJoCo driven by its pretrained policy, N robots at once (section V-A).

Exactly as ``../shared/g1/README.md`` describes: 500 Hz physics from ``scene.xml``, the policy at
50 Hz (every ``DECIMATION`` = 10 physics steps), the PD law
``tau = kp * (q_target - q) - kd * dq`` at every physics step with
``q_target = 0.25 * action + default``, the 47-float observation, the gait clock
``phase = (t mod 0.8) / 0.8`` from simulated time and the LSTM state zeroed at every reset.

Batching: one ``MjModel`` and one :class:`~sim_client.g1.policy.BatchedPolicy` call per policy
tick for all robots. :class:`G1BatchSim` keeps one ``MjData`` per robot (the navigation and
survey code read contacts and geom poses from it); :class:`G1StackedSim`, the collector's, keeps
all robots' states stacked in one ``mujoco.batch.Batch`` (one ``mjSTATE_INTEGRATION`` row per
robot): read-out and observation read qpos/qvel as live (N, .) views of those rows (no per-robot
copies), and one ``Batch.step(nstep=DECIMATION)`` call runs the physics of the whole batch in C.
MuJoCo documents the batch as bit-identical to a loop over one ``MjData`` per simulation, and
``tests/sim_client/g1/test_sim.py`` checks the two classes give identical states.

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


#: quaternion components (w, x, y, z) = 0..3 whose products projected_gravity sums
_GRAV_I = np.array([0, 3, 3, 0, 0, 3])
_GRAV_J = np.array([2, 1, 2, 1, 0, 3])
_GRAV_SIGN = np.array([-1.0, 1.0, 1.0])
_GRAV_SCALE = np.array([2.0, -2.0, -2.0])


def projected_gravity(quat: np.ndarray) -> np.ndarray:
    """Gravity direction in the body frame from (N, 4) quaternions (w, x, y, z), as the README:
    ``[2 (w y - z x), -2 (z y + w x), 1 - 2 (w^2 + z^2)]``.

    Computed as all six products at once, then the three sums and scalings (a few numpy calls
    instead of fifteen: the collector calls it every tick); each entry is the same IEEE
    arithmetic as the scalar formula (negation and scaling by 2 are exact), so the same bits.
    """
    prod = quat[:, _GRAV_I] * quat[:, _GRAV_J]  # w y, z x, z y, w x, w w, z z
    g = (prod[:, 0::2] + prod[:, 1::2] * _GRAV_SIGN) * _GRAV_SCALE
    g[:, 2] += 1.0
    return g


def quat_yaw(quat: np.ndarray) -> np.ndarray:
    """Heading angle (rotation about world z, ZYX convention) from (N, 4) quaternions (w,x,y,z)."""
    w, x, y, z = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def phase_of_steps(steps: np.ndarray | int) -> np.ndarray:
    """Gait phase (t mod 0.8) / 0.8 from the integer physics-step counter (exact, < 1)."""
    return (np.asarray(steps) % C.PHASE_PERIOD_STEPS) / C.PHASE_PERIOD_STEPS


def _phase_feature_table() -> np.ndarray:
    """``[sin, cos](2 pi phase)`` at every policy tick of one gait period, (PERIOD/DECIMATION,
    2): the observation's clock features by table look-up (the same expression on the same
    phases, so the same numbers; a test checks it)."""
    ang = 2.0 * np.pi * phase_of_steps(np.arange(0, C.PHASE_PERIOD_STEPS, C.DECIMATION))
    return np.stack([np.sin(ang), np.cos(ang)], axis=1)


#: see :func:`_phase_feature_table`; row ``(steps % PHASE_PERIOD_STEPS) // DECIMATION``
PHASE_FEATURES = _phase_feature_table()
assert C.PHASE_PERIOD_STEPS % C.DECIMATION == 0


def build_observation(
    qpos: np.ndarray,
    qvel: np.ndarray,
    command: np.ndarray,
    last_action: np.ndarray,
    phase: np.ndarray,
    gravity: np.ndarray | None = None,
    phase_features: np.ndarray | None = None,
) -> np.ndarray:
    """The policy's 47-float observation for N robots (README order), as float32.

    Args:
        qpos: (N, 19); qvel: (N, 18); command: (N, 3) body-frame [vx, vy, wz];
        last_action: (N, 12) previous raw policy output; phase: (N,) in [0, 1);
        gravity: ``projected_gravity(qpos[:, 3:7])`` if the caller has it already;
        phase_features: likewise the (N, 2) ``[sin, cos](2 pi phase)``.
    """
    if phase_features is None:
        ang = 2.0 * np.pi * phase
        phase_features = np.stack([np.sin(ang), np.cos(ang)], axis=1)
    # The parts in C.OBS_SLICES order, joined and rounded to float32 in one call (the policy
    # was trained on float32 observations; rounding here keeps us on its inputs).
    return np.concatenate(
        [
            qvel[:, 3:6] * C.ANG_VEL_SCALE,
            projected_gravity(qpos[:, 3:7]) if gravity is None else gravity,
            command * C.CMD_SCALE,
            (qpos[:, 7:] - C.DEFAULT_ANGLES) * C.DOF_POS_SCALE,
            qvel[:, 6:] * C.DOF_VEL_SCALE,
            last_action,
            phase_features,
        ],
        axis=1,
        dtype=np.float32,
    )


assert [s.start for s in C.OBS_SLICES.values()] == [0, 3, 6, 9, 21, 33, 45]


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


def readout_of(qpos: np.ndarray, qvel: np.ndarray, steps: np.ndarray) -> Readout:
    """The :class:`Readout` of N robots from qpos (N, 19), qvel (N, 18) and their physics-step
    counters (N,) (see the module docstring for the frames)."""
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
        t=steps * C.SIM_DT,
        px=qpos[:, 0].copy(),
        py=qpos[:, 1].copy(),
        yaw=yaw,
        vx=cy * vxw + sy * vyw,
        vy=-sy * vxw + cy * vyw,
        wz=wz,
        phase=phase_of_steps(steps),
        height=height.copy(),
        fallen=fallen,
    )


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


class G1Sim:
    """What :class:`G1BatchSim` and :class:`G1StackedSim` share: one model, one batched policy,
    the per-robot step counters, last actions and active flags, the read-out and the
    observation. Subclasses hold the physics state (``_qpos_qvel``, ``reset``, ``step``)."""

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
        self.policy = policy or BatchedPolicy.from_file(d / C.POLICY_FILE, n)
        self.policy.reset(n=n)
        self.init_noise = float(init_noise)
        self.steps = np.zeros(n, dtype=np.int64)
        self.last_action = np.zeros((n, C.NUM_ACTIONS))
        self.active = np.ones(n, dtype=bool)

    @property
    def n(self) -> int:
        return int(self.steps.shape[0])

    def _initial_joints(self, seed: int | np.random.SeedSequence) -> np.ndarray:
        """The default pose plus ``U(-init_noise, init_noise)`` drawn from ``seed``."""
        q = C.DEFAULT_ANGLES.copy()
        if self.init_noise > 0.0:
            rng = np.random.default_rng(seed)
            q += rng.uniform(-self.init_noise, self.init_noise, size=q.shape)
        return q

    def _reset_common(self, i: int) -> None:
        self.steps[i] = 0
        self.last_action[i] = 0.0
        self.policy.reset(rows=slice(i, i + 1))
        self.active[i] = True

    def reset(
        self,
        i: int,
        seed: int | np.random.SeedSequence = 0,
        x: float = 0.0,
        y: float = 0.0,
        yaw: float = 0.0,
    ) -> None:
        raise NotImplementedError

    def step(self, command: np.ndarray) -> None:
        raise NotImplementedError

    def _qpos_qvel(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def reset_all(self, seeds: list[int] | None = None) -> None:
        """Reset every robot at the origin facing +x (``seeds[i]`` for the joint noise)."""
        for i in range(self.n):
            self.reset(i, 0 if seeds is None else seeds[i])

    def readout(self) -> Readout:
        """The planar state of every robot now (see the module docstring for the frames)."""
        qpos, qvel = self._qpos_qvel()
        return readout_of(qpos, qvel, self.steps)

    def fallen(self) -> np.ndarray:
        """Which robots are fallen now (``readout().fallen``)."""
        return self.readout().fallen

    def planar_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of qpos[:, :7] and qvel[:, :6] now: all :func:`readout_of` reads (with the
        step counters), so a log can be read out later from stacked snapshots."""
        qpos, qvel = self._qpos_qvel()
        return qpos[:, :7].copy(), qvel[:, :6].copy()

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

    def _targets(self, command: np.ndarray) -> np.ndarray:
        """Observe, run the policy for all robots: the (N, 12) joint targets of this tick."""
        obs = self.observation(command)
        action = self.policy(obs)
        self.last_action = action
        return action * C.ACTION_SCALE + C.DEFAULT_ANGLES


class G1BatchSim(G1Sim):
    """N G1 robots, each with its own ``MjData``, sharing one model and one batched policy.

    Typical use (the navigation runs; the collector uses :class:`G1StackedSim`)::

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
        """Arguments as :class:`G1Sim`."""
        super().__init__(n, assets_dir, pd=pd, policy=policy, init_noise=init_noise,
                         model=model)
        self.datas = [self._mj.MjData(self.model) for _ in range(n)]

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
        d.qpos[7:] = self._initial_joints(seed)
        d.ctrl[:] = 0.0
        mj.mj_forward(self.model, d)
        self._reset_common(i)

    def _qpos_qvel(self) -> tuple[np.ndarray, np.ndarray]:
        return (np.stack([d.qpos for d in self.datas]), np.stack([d.qvel for d in self.datas]))

    def step(self, command: np.ndarray) -> None:
        """One policy tick: observe, run the policy for all robots, then 10 physics steps.

        Robots with ``active[i] == False`` (ended episodes) are not stepped; they still go
        through the batched policy so the batch shape, and hence the floating-point path of
        every other robot, does not depend on which robots have stopped.
        """
        target = self._targets(command)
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


class G1StackedSim(G1Sim):
    """N G1 robots whose states are the rows of one ``mujoco.batch.Batch`` (the collector's).

    Same interface and the same numbers as :class:`G1BatchSim` with ``pd="engine"`` (MuJoCo
    documents the batch as bit-identical to a loop over one ``MjData`` per simulation; a test
    checks it on this model), but: :attr:`qpos`, :attr:`qvel` and :attr:`ctrl` are live
    (N, .) views of the stacked state rows, so the read-out and the observation read them
    without copying N ``MjData`` fields, and one :meth:`step` runs the ``DECIMATION`` physics
    steps of every active robot in one C call (``nthread`` threads, default 1: the collector's
    parallelism is its worker processes). There is no per-robot ``MjData``; :meth:`data`
    materialises one robot's state into a new one.
    """

    def __init__(
        self,
        n: int,
        assets_dir: str | os.PathLike[str] | None = None,
        *,
        policy: BatchedPolicy | None = None,
        init_noise: float = 0.0,
        model=None,
        nthread: int = 1,
    ) -> None:
        """Arguments as :class:`G1Sim` (PD always in the engine); ``nthread`` the batch's
        threads."""
        from mujoco import batch

        super().__init__(n, assets_dir, pd="engine", policy=policy, init_noise=init_noise,
                         model=model)
        self.batch = batch.Batch(self.model, n, nthread=nthread)
        self.qpos = self.batch.bind("qpos")
        self.qvel = self.batch.bind("qvel")
        self.ctrl = self.batch.bind("ctrl")
        self._all = np.arange(n)
        self._gravity: np.ndarray | None = None  # this tick's, from fallen(); None once stale

    def reset(
        self,
        i: int,
        seed: int | np.random.SeedSequence = 0,
        x: float = 0.0,
        y: float = 0.0,
        yaw: float = 0.0,
    ) -> None:
        """As :meth:`G1BatchSim.reset`: ``mj_resetData``, the pose, zero ``ctrl``, then
        ``mj_forward``, on robot ``i``'s row."""
        mj = self._mj
        ids = self._all[i : i + 1]
        self.batch.reset(ids, stage=mj.mjtStage.mjSTAGE_NONE)
        self.qpos[i, 0:3] = (x, y, C.INITIAL_PELVIS_HEIGHT)
        self.qpos[i, 3:7] = (np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0))
        self.qpos[i, 7:] = self._initial_joints(seed)
        self.ctrl[i] = 0.0
        self.batch.forward(ids)
        self._reset_common(i)
        self._gravity = None

    def _qpos_qvel(self) -> tuple[np.ndarray, np.ndarray]:
        return self.qpos, self.qvel

    def fallen(self) -> np.ndarray:
        """Which robots are fallen now: ``readout().fallen`` without the rest of the read-out;
        keeps the projected gravity it computes for this tick's :meth:`observation`."""
        g = projected_gravity(self.qpos[:, 3:7])
        self._gravity = g
        return (self.qpos[:, 2] < C.FALL_HEIGHT) | (g[:, 2] > -np.cos(C.FALL_TILT))

    def observation(self, command: np.ndarray) -> np.ndarray:
        """As :meth:`G1Sim.observation`, reusing the gravity of this tick's :meth:`fallen`."""
        return build_observation(
            self.qpos,
            self.qvel,
            np.asarray(command, dtype=np.float64),
            self.last_action,
            phase_of_steps(self.steps),
            self._gravity,
            # the step counters are multiples of DECIMATION (a reset zeroes them)
            PHASE_FEATURES[(self.steps % C.PHASE_PERIOD_STEPS) // C.DECIMATION],
        )

    def data(self, i: int):  # -> mujoco.MjData
        """Robot ``i``'s state in a new ``MjData`` (derived fields not computed)."""
        return self.batch.get_data(i)

    def step(self, command: np.ndarray) -> None:
        """One policy tick, as :meth:`G1BatchSim.step`: observe, the batched policy for all
        robots, then ``DECIMATION`` physics steps of the active ones in one batch call."""
        target = self._targets(command)
        self._gravity = None
        if self.active.all():
            self.ctrl[:] = target
            self.batch.step(nstep=C.DECIMATION)
            self.steps += C.DECIMATION
            return
        ids = np.flatnonzero(self.active)
        if ids.size:
            self.ctrl[ids] = target[ids]
            self.batch.step(ids, nstep=C.DECIMATION)
            self.steps[ids] += C.DECIMATION
