"""Closed-loop navigation (paper section VI-D): the scenarios (maps, start/goal sets,
footprints; :mod:`.scenarios`, built-ins in ``scenarios/*.json``), the loop shared by the
simulator and the physical-robot relay (:mod:`.loop`: robot state, the source/sink/session
interfaces, the episode runner, its summary; no mujoco or torch), the simulated G1 as the
loop's robot (:mod:`.sim_robot`) and one simulated episode end to end (:mod:`.navigate`).
"""
