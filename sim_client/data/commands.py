"""Velocity-command schedules for data collection (paper section V-B, after Kim et al. 2022).

A command u = [vx, vy, wz] (body frame) is drawn every ``interval_s`` = 0.5 s and held between
draws. With per-dimension range [lo, hi] and width w = hi - lo, the k-th draw u_k is:

* ``uniform`` (uniform random):      u_k ~ U(lo, hi), i.i.d.
* ``linear`` (linearly correlated):  u_0 ~ U(lo, hi);
  u_k = clip(u_{k-1} + d_k, lo, hi),  d_k ~ U(-a w, a w), a = ``linear_step`` (default 0.2).
  A random walk with bounded, uniformly distributed increments: |u_k - u_{k-1}| <= a w.
* ``normal`` (normally correlated):  u_0 ~ U(lo, hi);
  u_k = clip(u_{k-1} + e_k, lo, hi),  e_k ~ N(0, (s w)^2), s = ``normal_sigma`` (default 0.1).
  A Gaussian random walk: increments unbounded in law, std s w before clipping.

The three dimensions are drawn independently. Gait-phase coverage: u_0 holds from the
first logged tick until a per-trajectory offset drawn uniformly from the ticks 1..40 (0.02 to
0.80 s, one gait period), later draws every 0.5 s after it. Over trajectories the gait phase at
the command changes is therefore uniform over the 40 phases a 50 Hz tick can see, and within one
trajectory 0.5 s against the 0.8 s period steps through 8 of them.
``docs/sim_client.md`` holds the same definitions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sim_client.errors import ConfigError
from sim_client.g1 import constants as C

Strategy = Literal["uniform", "linear", "normal"]
STRATEGIES: tuple[Strategy, ...] = ("uniform", "linear", "normal")


@dataclass(frozen=True)
class CommandConfig:
    """Command ranges and strategy parameters (settings; defaults the policy tracks).

    Attributes:
        vx, vy, wz: (lo, hi) ranges in m/s, m/s, rad/s.
        interval_s: hold time of each command (0.5 s in the paper).
        linear_step: a, the uniform increment half-width as a fraction of the range width.
        normal_sigma: s, the Gaussian increment std as a fraction of the range width.
        randomize_offset: draw the first change tick uniformly in 1..PHASE_PERIOD/POLICY_DT.
    """

    vx: tuple[float, float] = (-0.8, 0.8)
    vy: tuple[float, float] = (-0.3, 0.3)
    wz: tuple[float, float] = (-0.8, 0.8)
    interval_s: float = 0.5
    linear_step: float = 0.2
    normal_sigma: float = 0.1
    randomize_offset: bool = True
    _lo: np.ndarray = field(init=False, repr=False, compare=False)
    _hi: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lo = np.array([self.vx[0], self.vy[0], self.wz[0]], dtype=np.float64)
        hi = np.array([self.vx[1], self.vy[1], self.wz[1]], dtype=np.float64)
        if not np.all(hi >= lo):
            raise ConfigError(f"command ranges need lo <= hi, got {self.ranges_dict()}")
        ticks = self.interval_s / C.POLICY_DT
        if self.interval_s <= 0 or abs(ticks - round(ticks)) > 1e-9:
            raise ConfigError(f"interval_s must be a positive multiple of {C.POLICY_DT} s")
        if self.linear_step <= 0 or self.normal_sigma <= 0:
            raise ConfigError("linear_step and normal_sigma must be positive")
        object.__setattr__(self, "_lo", lo)
        object.__setattr__(self, "_hi", hi)

    @property
    def lo(self) -> np.ndarray:
        return self._lo

    @property
    def hi(self) -> np.ndarray:
        return self._hi

    @property
    def interval_ticks(self) -> int:
        return round(self.interval_s / C.POLICY_DT)

    def ranges_dict(self) -> dict[str, list[float]]:
        return {"vx": list(self.vx), "vy": list(self.vy), "wz": list(self.wz)}


def check_strategy(name: str) -> Strategy:
    """``name`` if it is a known strategy; a ConfigError listing the valid names otherwise."""
    if name not in STRATEGIES:
        raise ConfigError(f"unknown strategy {name!r}; valid: {', '.join(STRATEGIES)}")
    return name


def draw_sequence(
    strategy: Strategy, n_draws: int, cfg: CommandConfig, rng: np.random.Generator
) -> np.ndarray:
    """The (n_draws, 3) held commands u_0..u_{n-1} of one trajectory (module-doc definitions)."""
    check_strategy(strategy)
    lo, hi = cfg.lo, cfg.hi
    w = hi - lo
    u = np.empty((n_draws, 3))
    u[0] = rng.uniform(lo, hi)
    if strategy == "uniform":
        u[1:] = rng.uniform(lo, hi, size=(n_draws - 1, 3))
        return u
    for k in range(1, n_draws):
        if strategy == "linear":
            step = rng.uniform(-cfg.linear_step * w, cfg.linear_step * w)
        else:
            step = rng.normal(0.0, cfg.normal_sigma * w)
        u[k] = np.clip(u[k - 1] + step, lo, hi)
    return u


@dataclass(frozen=True)
class Schedule:
    """A per-tick command schedule.

    Attributes:
        commands: (ticks, 3) command in force at each policy tick.
        change_ticks: ticks (>= 1) at which a new draw takes effect.
        offset_ticks: the first change tick (the per-trajectory gait offset).
    """

    commands: np.ndarray
    change_ticks: np.ndarray
    offset_ticks: int


def make_schedule(
    strategy: Strategy, ticks: int, cfg: CommandConfig, rng: np.random.Generator
) -> Schedule:
    """Commands for ``ticks`` policy ticks: u_0 until the offset, then a new draw every interval.

    The offset is drawn first from ``rng`` so that it does not depend on the strategy.
    """
    period_ticks = round(C.PHASE_PERIOD / C.POLICY_DT)
    # Offset in [1, period_ticks]: tick 0 already holds u_0, so the earliest change is tick 1;
    # the set still spans one full gait period of phases.
    offset = int(rng.integers(1, period_ticks + 1)) if cfg.randomize_offset else cfg.interval_ticks
    changes = np.arange(offset, ticks, cfg.interval_ticks, dtype=np.int64)
    draws = draw_sequence(strategy, changes.size + 1, cfg, rng)
    idx = np.searchsorted(changes, np.arange(ticks), side="right")
    return Schedule(commands=draws[idx], change_ticks=changes, offset_ticks=offset)
