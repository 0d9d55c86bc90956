"""Relay of the physical robot (issue 7): its state to the service, the MPC's commands back.

``koopnav-sim relay`` runs :func:`sim_client.navigate.run_episode` (the loop shared with the
simulator) in wall-clock time, with the simulator replaced by a :class:`~.base.PoseSource` and a
:class:`~.base.Backend` behind a :class:`~.watchdog.Watchdog`. See ``docs/relay.md``.
"""
