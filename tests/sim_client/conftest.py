"""Fixtures of the sim_client tests: the G1 assets directory, skipped cleanly when absent.

The sim tests need mujoco, torch and the assets (``KOOPNAV_G1_ASSETS``; CI points it at
``../shared/g1``). Without any of them they skip with the reason, never fail.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

from sim_client.errors import AssetsError
from sim_client.g1.assets import check, problems


def _missing_modules() -> list[str]:
    return [m for m in ("mujoco", "torch") if importlib.util.find_spec(m) is None]


@pytest.fixture(scope="session")
def assets_dir() -> Path:
    """The verified G1 assets directory (skips the test when unavailable)."""
    missing = _missing_modules()
    if missing:
        pytest.skip(f"sim tests need {', '.join(missing)} (pip install -e '.[sim]')")
    env = os.environ.get("KOOPNAV_G1_ASSETS")
    if not env:
        pytest.skip("set KOOPNAV_G1_ASSETS to the G1 assets directory (e.g. ../shared/g1)")

    try:
        return check(env)
    except AssetsError as exc:
        pytest.skip(f"G1 assets unusable: {exc}")


@pytest.fixture(scope="session")
def raw_assets_dir() -> Path:
    """The assets directory for tests that only read files (no mujoco/torch needed)."""
    env = os.environ.get("KOOPNAV_G1_ASSETS")
    if not env or not Path(env).is_dir():
        pytest.skip("set KOOPNAV_G1_ASSETS to the G1 assets directory (e.g. ../shared/g1)")
    bad = problems(Path(env))
    if bad:
        pytest.skip(f"G1 assets in {env} do not verify: {bad[:3]}")
    return Path(env)
