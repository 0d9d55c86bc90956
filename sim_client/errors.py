"""The exceptions ``sim_client`` raises; nothing from mujoco, torch or httpx leaks past them."""

from __future__ import annotations


class SimClientError(Exception):
    """Base class of every error ``sim_client`` raises on purpose."""


class AssetsError(SimClientError):
    """The G1 assets are missing, corrupt, or could not be downloaded.

    The message names every offending file and says how to get the assets.
    """


class ConfigError(SimClientError, ValueError):
    """A setting (command range, strategy name, duration...) is invalid."""
