"""One logged trajectory of the robot's base, the unit every dataset is built from.

Columns (paper section IV-A): the state x = [px, py, yaw, vx, vy, wz] with px, py, yaw in the
world frame and vx, vy, wz in the robot's body frame; the command u = [cmd_vx, cmd_vy, cmd_wz]
in the body frame; optionally the gait-phase clock c in [0, 1) (section V-C).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from service.arrays import FloatArray

STATE_COLUMNS: tuple[str, ...] = ("px", "py", "yaw", "vx", "vy", "wz")
COMMAND_COLUMNS: tuple[str, ...] = ("cmd_vx", "cmd_vy", "cmd_wz")
REQUIRED_COLUMNS: tuple[str, ...] = ("t", *STATE_COLUMNS, *COMMAND_COLUMNS)
OPTIONAL_COLUMNS: tuple[str, ...] = ("phase",)
#: what a phase-augmented model appends to the state: [sin 2 pi c, cos 2 pi c] (section V-C)
PHASE_FEATURES: tuple[str, ...] = ("sin_phase", "cos_phase")


def model_state_dim(phase: bool) -> int:
    """n of a model's state: the 6 state columns, plus the 2 phase features with ``phase``."""
    return len(STATE_COLUMNS) + (len(PHASE_FEATURES) if phase else 0)


@dataclass(frozen=True)
class Trajectory:
    """A validated trajectory sampled at a fixed rate.

    Attributes:
        t: (N,) strictly increasing sample times in seconds.
        state: (N, 6) rows [px, py, yaw, vx, vy, wz]; yaw as logged (may be wrapped).
        command: (N, 3) body-frame velocity command in force at each sample.
        phase: (N,) gait clock in [0, 1), or None when the log has no phase column.
    """

    t: FloatArray
    state: FloatArray
    command: FloatArray
    phase: FloatArray | None = None

    @property
    def samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def rate_hz(self) -> float:
        return float((self.samples - 1) / (self.t[-1] - self.t[0]))

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def has_phase(self) -> bool:
        return self.phase is not None

    def to_arrays(self) -> dict[str, FloatArray]:
        """Column arrays in the log format (for NPZ storage and round-trips)."""
        out = {"t": self.t}
        for i, name in enumerate(STATE_COLUMNS):
            out[name] = self.state[:, i]
        for i, name in enumerate(COMMAND_COLUMNS):
            out[name] = self.command[:, i]
        if self.phase is not None:
            out["phase"] = self.phase
        return out

    @classmethod
    def from_arrays(cls, cols: dict[str, FloatArray]) -> Trajectory:
        """Inverse of :meth:`to_arrays`; no validation (see ``service.logs.parse_log``)."""
        state = np.column_stack([np.asarray(cols[c], dtype=np.float64) for c in STATE_COLUMNS])
        command = np.column_stack(
            [np.asarray(cols[c], dtype=np.float64) for c in COMMAND_COLUMNS]
        )
        phase = cols.get("phase")
        return cls(
            t=np.asarray(cols["t"], dtype=np.float64),
            state=state,
            command=command,
            phase=None if phase is None else np.asarray(phase, dtype=np.float64),
        )
