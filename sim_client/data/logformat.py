"""The collection log format, shared by the simulator's collection (:mod:`.collect`) and the
physical robot's (``koopnav-sim relay collect``, :mod:`sim_client.relay.collect`).

One row per 50 Hz policy tick, the columns of ``service.koopman.trajectory`` (:data:`LOG_COLUMNS`:
t, px, py, yaw, vx, vy, wz, cmd_vx, cmd_vy, cmd_wz, phase); ``phase`` is optional (hardware
reports none), every other column is required. A leaf module (numpy only), so the relay can
write the same files without importing the simulator.
"""

from __future__ import annotations

import io

import numpy as np

LOG_COLUMNS: tuple[str, ...] = (
    "t",
    "px",
    "py",
    "yaw",
    "vx",
    "vy",
    "wz",
    "cmd_vx",
    "cmd_vy",
    "cmd_wz",
    "phase",
)
LOG_FORMAT_VERSION = 1


def format_csv(rows: np.ndarray) -> str:
    """CSV text with a header; fixed formats so identical rows give identical bytes.

    ``rows`` has the 11 :data:`LOG_COLUMNS`, or the first 10 (no phase column)."""
    with_phase = rows.shape[1] == len(LOG_COLUMNS)
    buf = io.StringIO()
    buf.write(",".join(LOG_COLUMNS if with_phase else LOG_COLUMNS[:-1]) + "\n")
    for r in rows:
        buf.write(f"{r[0]:.3f}," + ",".join(f"{v:.9g}" for v in r[1:10])
                  + (f",{r[10]:.4f}\n" if with_phase else "\n"))
    return buf.getvalue()


def log_name(index: int) -> str:
    return f"traj_{index:05d}"
