"""koopnav's G1 simulation client: MuJoCo + the pretrained unitree_rl_gym policy, data
collection, the closed navigation loop, the paper's experiments and the physical-robot relay,
all talking to the service over HTTP only (:mod:`sim_client.client`).

Packages: :mod:`.g1` (the simulated robot), :mod:`.data` (collection), :mod:`.nav` (scenarios
and the loop), :mod:`.experiments` (benchmarks and demo), :mod:`.relay` (the physical robot),
:mod:`.cli` (``koopnav-sim``). Importing the package imports neither torch nor mujoco; the
modules that need them import them where used. docs/sim_client.md has the module map.
"""
