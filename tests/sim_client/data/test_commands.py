"""Command strategies of section V-B: ranges, documented statistics, gait-offset coverage.

Pure numpy: these run without mujoco, torch or the assets.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim_client.data.commands import STRATEGIES, CommandConfig, draw_sequence, make_schedule
from sim_client.errors import ConfigError
from sim_client.g1 import constants as C

CFG = CommandConfig()
N_DRAWS = 20000


def _draws(strategy: str, seed: int = 0) -> np.ndarray:
    return draw_sequence(strategy, N_DRAWS, CFG, np.random.default_rng(seed))  # type: ignore[arg-type]


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_commands_stay_in_range(strategy: str) -> None:
    u = _draws(strategy)
    assert np.all(u >= CFG.lo) and np.all(u <= CFG.hi)


def test_uniform_mean_and_variance() -> None:
    u = _draws("uniform")
    w = CFG.hi - CFG.lo
    # U(lo, hi): mean (lo+hi)/2, variance w^2/12; standard errors at n = 20000 are ~0.2 % of w.
    np.testing.assert_allclose(u.mean(axis=0), (CFG.lo + CFG.hi) / 2, atol=0.01 * w.max())
    np.testing.assert_allclose(u.var(axis=0), w**2 / 12, rtol=0.03)
    # i.i.d.: no lag-1 correlation.
    for j in range(3):
        assert abs(np.corrcoef(u[:-1, j], u[1:, j])[0, 1]) < 0.03


def test_linear_steps_bounded_uniform_and_correlated() -> None:
    u = _draws("linear")
    w = CFG.hi - CFG.lo
    d = np.diff(u, axis=0)
    assert np.all(np.abs(d) <= CFG.linear_step * w + 1e-12)
    # Away from the bounds no clipping happens, so steps are U(-a w, a w): variance (a w)^2 / 3.
    inner = (u[:-1] > CFG.lo + CFG.linear_step * w) & (u[:-1] < CFG.hi - CFG.linear_step * w)
    for j in range(3):
        dj = d[inner[:, j], j]
        np.testing.assert_allclose(dj.var(), (CFG.linear_step * w[j]) ** 2 / 3, rtol=0.05)
        assert np.corrcoef(u[:-1, j], u[1:, j])[0, 1] > 0.8


def test_normal_steps_gaussian_and_correlated() -> None:
    u = _draws("normal")
    w = CFG.hi - CFG.lo
    d = np.diff(u, axis=0)
    s = CFG.normal_sigma * w
    inner = (u[:-1] > CFG.lo + 4 * s) & (u[:-1] < CFG.hi - 4 * s)
    for j in range(3):
        dj = d[inner[:, j], j]
        np.testing.assert_allclose(dj.std(), s[j], rtol=0.05)
        assert abs(dj.mean()) < 0.05 * s[j]
        # Gaussian tails: about 4.6 % beyond 2 sigma (a uniform step would give none).
        assert 0.035 < np.mean(np.abs(dj) > 2 * s[j]) < 0.06
        assert np.corrcoef(u[:-1, j], u[1:, j])[0, 1] > 0.8


def test_schedule_holds_commands_and_changes_on_the_grid() -> None:
    rng = np.random.default_rng(3)
    ticks = 1000
    s = make_schedule("uniform", ticks, CFG, rng)
    changed = np.flatnonzero(np.any(np.diff(s.commands, axis=0) != 0, axis=1)) + 1
    np.testing.assert_array_equal(changed, s.change_ticks)
    assert 1 <= s.offset_ticks <= round(C.PHASE_PERIOD / C.POLICY_DT)
    assert np.all(np.diff(s.change_ticks) == CFG.interval_ticks)


def test_offset_covers_every_gait_phase() -> None:
    period = round(C.PHASE_PERIOD / C.POLICY_DT)
    offsets = [
        make_schedule("uniform", 100, CFG, np.random.default_rng(i)).offset_ticks
        for i in range(2000)
    ]
    counts = np.bincount(np.asarray(offsets) % period, minlength=period)
    assert counts.min() > 0  # all 40 tick phases occur at the first change
    assert counts.max() < 3 * counts.mean()


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ConfigError):
        CommandConfig(vx=(1.0, -1.0))
    with pytest.raises(ConfigError):
        CommandConfig(interval_s=0.013)
    with pytest.raises(ConfigError, match="valid: uniform, linear, normal"):
        draw_sequence("gauss", 3, CFG, np.random.default_rng(0))  # type: ignore[arg-type]
