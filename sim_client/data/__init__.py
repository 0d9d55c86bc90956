"""Data collection (paper section V-B): the velocity-command schedules (:mod:`.commands`) and
batched, reproducible collection of G1 trajectories into logs in the service's format
(:mod:`.collect`).
"""
