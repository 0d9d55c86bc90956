"""Shared test factories (one place, imported by every test module that needs data)."""

from __future__ import annotations

import io

import numpy as np

from service.koopman.trajectory import OPTIONAL_COLUMNS, REQUIRED_COLUMNS, Trajectory

#: log columns in their canonical order
COLUMNS: tuple[str, ...] = (*REQUIRED_COLUMNS, *OPTIONAL_COLUMNS)


def synthetic_trajectory(
    seed: int,
    duration: float = 60.0,
    rate: float = 50.0,
    *,
    phase: bool = True,
    lag: float = 0.3,
    sway: float = 0.03,
    command_period: float = 0.5,
    yaw0: float = 0.0,
) -> Trajectory:
    """A walking-base stand-in: body velocities follow uniform random commands (held for
    ``command_period``, offset randomly) with a first-order lag, plus a gait-phase sway of
    period 0.8 s; the pose integrates the body velocities through R(yaw). Yaw is logged wrapped.
    """
    rng = np.random.default_rng(seed)
    n = round(duration * rate) + 1
    t = np.arange(n) / rate
    offset = rng.uniform(0.0, command_period)
    k = np.floor((t - offset) / command_period).astype(int)
    levels = rng.uniform([-0.8, -0.3, -0.8], [0.8, 0.3, 0.8], size=(k.max() + 2, 3))
    cmd = levels[k + 1]
    c = np.mod(t + rng.uniform(0, 0.8), 0.8) / 0.8
    x = np.zeros((n, 6))
    v = np.zeros(3)
    p = np.array([0.0, 0.0, yaw0])
    dt = 1.0 / rate
    for i in range(n):
        s2 = np.array([np.sin(2 * np.pi * c[i]), 0.5 * np.cos(2 * np.pi * c[i]), 0.0])
        x[i, :3] = p
        x[i, 3:] = v + sway * s2
        v = v + dt / lag * (cmd[i] - v)
        cy, sy = np.cos(p[2]), np.sin(p[2])
        p = p + dt * np.array([cy * v[0] - sy * v[1], sy * v[0] + cy * v[1], v[2]])
    x[:, 2] = np.angle(np.exp(1j * x[:, 2]))
    return Trajectory(t=t, state=x, command=cmd, phase=c if phase else None)


def csv_bytes(
    cols: dict[str, np.ndarray] | Trajectory, *, order: tuple[str, ...] | None = None
) -> bytes:
    """Encode log columns as a CSV with a header row (full float precision via ``repr``)."""
    if isinstance(cols, Trajectory):
        cols = cols.to_arrays()
    names = list(order or [c for c in COLUMNS if c in cols] + [c for c in cols if c not in COLUMNS])
    n = len(next(iter(cols.values())))
    lines = [",".join(names)]
    lines += [",".join(repr(float(cols[c][i])) for c in names) for i in range(n)]
    return ("\n".join(lines) + "\n").encode("utf-8")


def npz_bytes(cols: dict[str, np.ndarray] | Trajectory) -> bytes:
    """Encode log columns as an NPZ archive (``numpy.savez``, one array per column)."""
    if isinstance(cols, Trajectory):
        cols = cols.to_arrays()
    buf = io.BytesIO()
    np.savez(buf, **cols)
    return buf.getvalue()
