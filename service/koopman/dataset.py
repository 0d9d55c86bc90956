"""From logs to transitions (paper section V-B).

Definitions (documented in docs/dataset.md too):

* **Model step.** A log sampled at r Hz is used at the model step ``dt`` by taking every
  s = dt * r-th sample; s must be a whole number (to 1 %), otherwise the fit is refused with a
  message naming ``dt``. No interpolation, so every state used is a logged state.
* **Command of a step.** The command u_t of the step from sample i to sample i + s is the mean
  of the logged commands at samples i, ..., i + s - 1 (each logged command holds until the next
  sample). When the command changes inside the step, u_t is the time-weighted average of the
  commands that were in force, i.e. the integral of the command over the step divided by dt.
  A G1 probe found this cut the one-step yaw-rate error from 0.40 to 0.10 rad/s compared with
  taking the command at the start of the step.
* **Windows.** A window is ``window`` consecutive model steps (``window`` states and
  ``window - 1`` commands). Windows start at raw samples 0, k, 2k, ... with k =
  ``window_stride`` (default 1: every raw sample), so windows start at every gait phase and at
  every alignment between model steps and command changes, not only on step boundaries (with
  0.5 s steps and a 0.8 s gait, step-aligned starts see just 8 phases).
* **Local frame.** Yaw is unwrapped along the whole log first; every state of a window is then
  expressed in the frame of the window's first state (position rotated by -yaw0, heading
  relative to yaw0, body-frame velocities unchanged), so each window starts at [0, 0, 0, ...].
* **Phase.** With phase augmentation [sin 2 pi c, cos 2 pi c] is appended to each state.
* **Transitions.** Each window contributes ``window - 1`` transitions (x_k, u_k, x_{k+1}).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from service.arrays import FloatArray, IndexArray
from service.errors import DatasetError
from service.koopman.frames import to_local
from service.koopman.spec import DatasetSpec
from service.koopman.trajectory import Trajectory, model_state_dim

STRIDE_TOLERANCE = 0.01


def step_stride(traj: Trajectory, dt: float, index: int = 0) -> int:
    """Samples per model step, s = dt * rate; refuses a non-integer ratio."""
    ratio = dt * traj.rate_hz
    s = round(ratio)
    # 1 %: timestamps rounded or jittered by the logger still give the intended stride.
    if s < 1 or abs(ratio - s) > STRIDE_TOLERANCE * ratio:
        raise DatasetError(
            f"dt = {dt} s is not a whole number of samples of log {index} "
            f"(rate {traj.rate_hz:.6g} Hz gives {ratio:.6g} samples per step)",
            field="dt",
        )
    return s


@dataclass(frozen=True)
class _Prepared:
    state: FloatArray  # (N, n) unwrapped yaw, phase appended when used
    cmd_cumsum: FloatArray  # (N + 1, 3)
    stride: int
    starts: IndexArray  # raw sample index of each window start


@dataclass(frozen=True)
class WindowSet:
    """Sliding windows over a set of trajectories, materialised chunk by chunk.

    Memory stays proportional to the logs, not to the (much larger) number of windows.
    """

    prepared: tuple[_Prepared, ...]
    window: int
    phase: bool
    dt: float
    traj_ids: tuple[int, ...]

    @property
    def state_dim(self) -> int:
        return model_state_dim(self.phase)

    @property
    def n_windows(self) -> int:
        return int(sum(p.starts.size for p in self.prepared))

    @property
    def transitions(self) -> int:
        return self.n_windows * (self.window - 1)

    def iter_chunks(
        self, max_windows: int = 4096, select: IndexArray | None = None
    ) -> Iterator[tuple[FloatArray, FloatArray]]:
        """Yield (states (w, L, n), commands (w, L-1, 3)) in the windows' local frames.

        ``select`` optionally restricts to global window indices (sorted).
        """
        L = self.window
        offset = 0
        steps = np.arange(L)
        for p in self.prepared:
            starts = p.starts
            if select is not None:
                lo, hi = np.searchsorted(select, [offset, offset + starts.size])
                starts = starts[select[lo:hi] - offset]
            offset += p.starts.size
            for c0 in range(0, starts.size, max_windows):
                st = starts[c0 : c0 + max_windows]
                idx = st[:, None] + p.stride * steps[None, :]  # (w, L)
                x = p.state[idx]  # (w, L, n)
                x = to_local(x, x[:, :1, :3])
                a = idx[:, :-1]
                u = (p.cmd_cumsum[a + p.stride] - p.cmd_cumsum[a]) / p.stride
                yield x, u

    def iter_chunks_reporting(
        self, progress: Callable[[float, str], None], max_windows: int = 512
    ) -> Iterator[tuple[FloatArray, FloatArray]]:
        """:meth:`iter_chunks`, calling ``progress(fraction, message)`` after each chunk."""
        total = max(self.n_windows, 1)
        done = 0
        for x, u in self.iter_chunks(max_windows):
            yield x, u
            done += x.shape[0]
            progress(done / total, f"accumulating {done}/{total} windows")

    def subset(self, traj_positions: Sequence[int]) -> WindowSet:
        return WindowSet(
            prepared=tuple(self.prepared[i] for i in traj_positions),
            window=self.window,
            phase=self.phase,
            dt=self.dt,
            traj_ids=tuple(self.traj_ids[i] for i in traj_positions),
        )


def build_windows(
    trajs: Sequence[Trajectory],
    spec: DatasetSpec,
    phase: bool,
    traj_ids: Sequence[int] | None = None,
) -> WindowSet:
    """Prepare sliding windows for every trajectory (see the module docstring).

    Trajectories too short for one window contribute none; if no trajectory has a window the
    dataset is refused with the length that is needed.
    """
    ids = list(range(len(trajs))) if traj_ids is None else list(traj_ids)
    prepared: list[_Prepared] = []
    for traj, tid in zip(trajs, ids, strict=True):
        clock = traj.phase
        if phase and clock is None:
            raise DatasetError(
                f"log {tid} has no phase column but phase augmentation is on",
                field=f"logs[{tid}]",
            )
        s = step_stride(traj, spec.dt, tid)
        span = (spec.window - 1) * s
        last_start = traj.samples - 1 - span
        starts = (
            np.arange(0, last_start + 1, spec.window_stride, dtype=np.intp)
            if last_start >= 0
            else np.zeros(0, dtype=np.intp)
        )
        x = traj.state.copy()
        x[:, 2] = np.unwrap(x[:, 2])
        if phase and clock is not None:
            ang = 2.0 * np.pi * clock
            x = np.column_stack([x, np.sin(ang), np.cos(ang)])
        cs = np.vstack([np.zeros((1, 3)), np.cumsum(traj.command, axis=0)])
        prepared.append(_Prepared(state=x, cmd_cumsum=cs, stride=s, starts=starts))
    ws = WindowSet(tuple(prepared), spec.window, phase, spec.dt, tuple(ids))
    if ws.n_windows == 0:
        need = max(
            ((spec.window - 1) * step_stride(t, spec.dt, i) + 1) / t.rate_hz
            for i, t in zip(ids, trajs, strict=True)
        ) if trajs else float("nan")
        raise DatasetError(
            f"no log is long enough for one window of {spec.window} steps of {spec.dt} s "
            f"(needs about {need:.3g} s of data)",
            field="window",
        )
    return ws


def split_by_trajectory(
    n: int, validation_fraction: float, seed: int
) -> tuple[list[int], list[int]]:
    """Shuffle trajectory indices with ``seed`` and hold out ``validation_fraction`` of them.

    The split is by trajectory, never by window: overlapping windows of one log would otherwise
    leak the validation data into training.
    """
    if validation_fraction <= 0.0:
        return list(range(n)), []
    if n < 2:
        raise DatasetError(
            "a validation split needs at least 2 logs (or set validation_fraction to 0)",
            field="validation_fraction",
        )
    order = np.random.default_rng(seed).permutation(n)
    n_val = min(max(1, round(validation_fraction * n)), n - 1)
    return sorted(order[n_val:].tolist()), sorted(order[:n_val].tolist())
