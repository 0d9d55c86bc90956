"""The physical-robot relay: the robot's state to the service, the MPC's commands back.

``koopnav-sim relay`` runs :func:`sim_client.nav.loop.run_episode` (the loop shared with the
simulator) in wall-clock time, with the simulator replaced by a pose source (:mod:`.odom`,
:mod:`.mocap`) and a command backend (:mod:`.unitree`, :mod:`.homie`) behind the safety layer
of :mod:`.watchdog`; :mod:`.base` holds the two hardware contracts and :mod:`.run` the wiring.
It depends on the loop, the HTTP client, the scenarios and the robot constants only, never on
the simulated robot or the experiments. See ``docs/relay.md``.
"""
