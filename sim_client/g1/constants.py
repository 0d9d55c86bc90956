"""Every constant of the Unitree G1 simulation and its pretrained policy, written once.

The pattern is mujoco_playground's ``locomotion/g1/g1_constants.py``: the rest of ``sim_client``
imports these names and never restates a number. The values come from the upstream deploy config
(unitree_rl_gym ``deploy/deploy_mujoco/configs/g1.yaml``, shipped here as ``deploy_g1.yaml``) and
the asset README (``../shared/g1/README.md``). They reproduce the robot of the paper's section V-A
on MuJoCo instead of IsaacGym.
"""

from __future__ import annotations

import numpy as np

# --- assets (file names as they lie in the assets directory; see assets_manifest.json) ---------
SCENE_XML = "scene.xml"
ROBOT_XML = "g1_12dof.xml"
POLICY_FILE = "policy_motion.pt"
DEPLOY_CONFIG = "deploy_g1.yaml"
LICENSE_FILE = "LICENSE"
MESH_DIR = "meshes"

# --- kinematics ---------------------------------------------------------------------------------
#: The 12 actuated joints in MJCF order; ``qpos[7:]`` and ``qvel[6:]`` follow this order.
JOINT_NAMES: tuple[str, ...] = tuple(
    f"{side}_{j}_joint"
    for side in ("left", "right")
    for j in ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll")
)
NUM_ACTIONS = 12
ROOT_BODY = "pelvis"
#: Pelvis height of the MJCF's initial pose (``<body name="pelvis" pos="0 0 0.793">``).
INITIAL_PELVIS_HEIGHT = 0.793

# --- PD control (tau = kp * (q_target - q) - kd * dq at every physics step) --------------------
_KP_LEG = (100.0, 100.0, 100.0, 150.0, 40.0, 40.0)
_KD_LEG = (2.0, 2.0, 2.0, 4.0, 2.0, 2.0)
_DEFAULT_LEG = (-0.1, 0.0, 0.0, 0.3, -0.2, 0.0)
KP: np.ndarray = np.array(_KP_LEG * 2, dtype=np.float64)
KD: np.ndarray = np.array(_KD_LEG * 2, dtype=np.float64)
DEFAULT_ANGLES: np.ndarray = np.array(_DEFAULT_LEG * 2, dtype=np.float64)
#: ``q_target = ACTION_SCALE * action + DEFAULT_ANGLES``.
ACTION_SCALE = 0.25

# --- timing -------------------------------------------------------------------------------------
SIM_DT = 0.002  # physics step, s (500 Hz)
DECIMATION = 10  # physics steps per policy step
POLICY_DT = SIM_DT * DECIMATION  # 0.02 s (50 Hz): also the log's sample period
POLICY_HZ = 1.0 / POLICY_DT
PHASE_PERIOD = 0.8  # gait clock period, s
#: The gait period in physics steps (400). The phase is computed from the integer step counter,
#: ``(steps mod 400) / 400``, which equals ``(t mod 0.8) / 0.8`` without float round-off (so a
#: logged phase can never round up to 1.0).
PHASE_PERIOD_STEPS = round(PHASE_PERIOD / SIM_DT)

# --- observation (47 float32, order as in the README) ------------------------------------------
ANG_VEL_SCALE = 0.25
DOF_POS_SCALE = 1.0
DOF_VEL_SCALE = 0.05
CMD_SCALE: np.ndarray = np.array((2.0, 2.0, 0.25), dtype=np.float64)
NUM_OBS = 47
OBS_SLICES: dict[str, slice] = {
    "ang_vel": slice(0, 3),
    "gravity": slice(3, 6),
    "command": slice(6, 9),
    "dof_pos": slice(9, 21),
    "dof_vel": slice(21, 33),
    "last_action": slice(33, 45),
    "phase": slice(45, 47),
}

# --- policy network (TorchScript ``memory`` LSTM + ``actor`` MLP) -------------------------------
LSTM_HIDDEN = 64
ACTOR_HIDDEN = 32

# --- training command ranges (upstream legged_robot_config.py ``commands.ranges``) -------------
TRAIN_COMMAND_RANGE = ((-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0))

# --- fall detection (ours, not upstream; see docs/sim_client.md) -------------------------------
FALL_HEIGHT = 0.5  # m: pelvis below this counts as fallen
#: A fall also when the body z axis tilts more than this from vertical (rad), i.e. when the
#: projected gravity's z component rises above -cos(FALL_TILT).
FALL_TILT = 1.0

# --- navigation footprint (ours; sim_client.g1.world.measure_footprint, docs/navigation.md) --
#: Circles (dx, dy, r) in the pelvis heading frame covering every collision geom of the robot
#: while walking straight at 0.5 m/s (extent x -0.192..0.369 m: the fixed arms put the hands
#: 0.37 m ahead; y -0.193..0.191 m): 5 circles on the heading axis, radii fitted per circle
#: (each slice of the body its own radius, rounded up to the mm). Half width 0.194 m: the
#: widest point itself (no cover with centres on the heading axis is narrower); reach
#: x -0.253..0.434 m. The geometry only: the pelvis' gait sway about its smoothed path
#: (:data:`G1_GAIT_SWAY`) is left to the MPC's safety margin, which must exceed it.
#: Measured with ``measure_footprint(k=5, walk_s=4.0, fitted=True, with_sway=False)``; a sim
#: test re-measures it. Named ``g1_measured``.
G1_MEASURED_FOOTPRINT: tuple[tuple[float, float, float], ...] = (
    (-0.08, 0.0, 0.173),
    (0.001, 0.0, 0.194),
    (0.082, 0.0, 0.192),
    (0.162, 0.0, 0.188),
    (0.243, 0.0, 0.191),
)
#: The pelvis' largest lateral deviation (m) from its one-gait-period moving average over the
#: same walk (the forward one is 0.0074 m): what the MPC, predicting the smoothed motion,
#: cannot see, so the default margin (DEFAULT_MARGIN) must be larger.
G1_GAIT_SWAY = 0.0124
#: The body-frame commands [vx, vy, wz] of the gait survey (``measure_footprint(gaits=...)``):
#: straight, turning (also in place), lateral steps at 0.2 m/s and combinations.
G1_SURVEY_GAITS: tuple[tuple[float, float, float], ...] = (
    (0.5, 0.0, 0.0), (0.8, 0.0, 0.0), (0.3, 0.0, 0.6), (0.3, 0.0, -0.6), (0.5, 0.0, 0.8),
    (0.5, 0.0, -0.8), (0.0, 0.0, 0.8), (0.0, 0.0, -0.8), (0.0, 0.2, 0.0), (0.0, -0.2, 0.0),
    (0.5, 0.2, 0.0), (0.5, -0.2, 0.0), (0.3, 0.2, 0.5), (0.3, -0.2, -0.5),
)
#: The union over G1_SURVEY_GAITS, 3 s each, 5 fitted circles, geometry only (sway 0.0154 m):
#: extent x -0.266..0.374, y -0.205..0.220 m; half width 0.220 m. Turning and lateral steps
#: reach 2.6 cm further to the side than the straight walk; walking sideways at 0.3 m/s
#: (not in the survey) reaches y 0.221. Named ``g1_all_gaits``: wider than corridor_46 allows
#: with any margin over 0.01 m. The default margin (0.02 m) does not cover it: see
#: DEFAULT_MARGIN and PATH_CLEARANCE_EXTRA (docs/navigation.md).
G1_ALL_GAITS_FOOTPRINT: tuple[tuple[float, float, float], ...] = (
    (-0.218, 0.0, 0.217),
    (-0.11, 0.0, 0.218),
    (-0.002, 0.0, 0.22),
    (0.106, 0.0, 0.21),
    (0.214, 0.0, 0.213),
)
#: The earlier cover (before issue 13): 3 equal circles, ``measure_footprint(k=3)``, half width
#: 0.213 m. Named ``g1_measured_k3``; the tables in docs/navigation.md before issue 13 used it.
G1_MEASURED_FOOTPRINT_K3: tuple[tuple[float, float, float], ...] = (
    (-0.04, 0.0, 0.213),
    (0.098, 0.0, 0.213),
    (0.236, 0.0, 0.213),
)

# --- command bounds of the navigation MPC (the service's built-in "g1" robot profile) --------
#: Body-frame (lo, hi) per vx (m/s), vy (m/s), wz (rad/s): the ranges the data collection draws
#: (sim_client.data.commands.CommandConfig), inside TRAIN_COMMAND_RANGE, so a fitted model has
#: data there and the policy tracks them. The service's g1 profile (service/robot.py) holds the
#: same numbers (it cannot import sim_client; a test checks that they agree).
G1_COMMAND_BOUNDS: tuple[tuple[float, float], ...] = ((-0.8, 0.8), (-0.3, 0.3), (-0.8, 0.8))

# --- navigation defaults of every CLI (navigate, bench-nav, demo, relay) ----------------------
#: The footprint a run uses unless told otherwise: the measured one (the paper's circles do not
#: contain the G1's arms; docs/navigation.md). "paper" (each map's own) stays available by name.
DEFAULT_FOOTPRINT = "g1_measured"
#: The MPC's safety margin (m) beyond the footprint: the gait sway (G1_GAIT_SWAY, 0.012 m) and
#: the turning gaits (up to 0.201 m half width against 0.194 m walking straight: 0.007 m).
#: It does not cover stepping sideways at 0.3 m/s (0.221 m; G1_ALL_GAITS_FOOTPRINT's 0.220 m):
#: with the path kept off the walls where there is room (PATH_CLEARANCE_EXTRA) the robot
#: does not step sideways along a wall. Chosen by the sweeps of issue 13 (docs/navigation.md,
#: "The safety margin"): with PATH_CLEARANCE_EXTRA, 0.02 m is collision-free on the five
#: paper maps x 5 seeds and passes corridor_46 (0.46 m: 0.194 + 0.02 leaves 1.6 cm a side);
#: 0.03 m leaves 6 mm a side there, which the robot rarely passes (1 of 5).
DEFAULT_MARGIN = 0.02
#: How much wider than the footprint's half width the session's A* path keeps from the walls,
#: tried in this order, the first that leaves a path winning (the half width itself, extra 0,
#: is always the last try): the path is the MPC's reference, and one that hugs corners at the
#: half width makes the MPC ride its margin through every turn, where the turning gait is
#: widest (issue 13 part C: maze episodes at margin 0.02 touched the walls in 10 of 10 with a
#: half-width path, 0 of 10 with +0.1 m; docs/navigation.md, "The A* clearance"). The same
#: numbers as the service's ``service.robot.PATH_CLEARANCE_EXTRA``, what a session tries when
#: the request gives no clearance (the service cannot import sim_client; a test checks them).
PATH_CLEARANCE_EXTRA: tuple[float, ...] = (0.1, 0.05)

assert DEFAULT_MARGIN > G1_GAIT_SWAY

assert PHASE_PERIOD_STEPS * SIM_DT == PHASE_PERIOD
assert len(JOINT_NAMES) == NUM_ACTIONS == KP.size == KD.size == DEFAULT_ANGLES.size
assert OBS_SLICES["phase"].stop == NUM_OBS
