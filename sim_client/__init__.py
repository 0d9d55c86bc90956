"""koopnav's G1 simulation client: MuJoCo + the pretrained unitree_rl_gym policy, batched data
collection (paper section V-A/V-B). Importing the package imports neither torch nor mujoco;
``sim_client.sim``, ``sim_client.policy`` and ``sim_client.collect`` import them where used.
"""
