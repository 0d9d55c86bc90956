"""``koopnav-sim relay collect``: training data from the physical robot's own controller.

The model flown on a G1 must be fitted on the G1's built-in (or HOMIE's) controller, not on
our simulator's policy. This drives the robot with the simulator's command schedules
(:func:`sim_client.data.commands.make_schedule`: ``uniform``, ``linear``, ``normal``, a new
draw every 0.5 s after a random offset within one gait period) and writes the same logs as
``koopnav-sim collect`` (:mod:`sim_client.data.logformat`: 50 Hz rows ``t, px, py, yaw, vx, vy,
wz, cmd_vx, cmd_vy, cmd_wz`` and ``phase`` when the pose source reports it; yaw unwrapped; a
sidecar JSON per trajectory and ``summary.json``), which ``POST /v1/logs`` takes.

Safety: the robot link is the relay's (:class:`~sim_client.relay.watchdog.Watchdog`: clamping
to ``--vx/--vy/--wz``, every command sent with ``ttl`` = the deadline, the guard thread that
stops the robot when the pose or the loop is older than the deadline, the backend's error and
FSM checks), plus a **geofence**: the scenario's free space shrunk by ``margin`` (its bounds
and its obstacles, as signed distances, :class:`Geofence`). Within ``soft`` of the fence's edge
the scheduled command is blended, linearly in the remaining clearance, with a walk back
inward (along the clearance gradient, i.e. away from the nearest edge, at ``home_speed``,
turning toward that direction); a pose outside the fence stops the robot and ends the run
(``outcome: geofence``). The log records the command actually sent (after blending and
clamping), so the data stay consistent with what the robot was told.

Stops: Ctrl-C and SIGTERM (exit 130 after the robot was stopped), the stop file (``--stop-file``:
it appearing ends the run at the next tick, ``outcome: operator_stop``), a stale pose or loop
(the watchdog stops the robot; the trajectory ends there, its rows before the incident kept),
the backend giving up (``robot_error``). Whatever ends the run, the rows of the trajectory in
progress are written if there are at least ``min_samples`` of them, and every incident is in
the summary's incident log.
"""

from __future__ import annotations

import json
import logging
import math
import os
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim_client.client import ServiceClient
from sim_client.data.commands import STRATEGIES, CommandConfig, check_strategy, make_schedule
from sim_client.data.logformat import LOG_COLUMNS, LOG_FORMAT_VERSION, format_csv, log_name
from sim_client.g1 import constants as C
from sim_client.nav.loop import RobotState
from sim_client.nav.scenarios import Scenario, load, min_signed_distance
from sim_client.relay.base import RelayError
from sim_client.relay.run import RelayRun, open_robot
from sim_client.relay.watchdog import Limits, Watchdog, stopping_the_robot

log = logging.getLogger("koopnav.relay")

#: what ``relay collect --fit`` fits: the default structured model *without* phase, because
#: hardware reports no gait phase; on held-out simulator logs it loses ~10 % of 12-step
#: position accuracy against the true phase (benchmarks/bench_phase.py, docs/relay.md)
FIT_MODEL: dict[str, Any] = {"kind": "se2_koopman", "phase": False}


@dataclass(frozen=True)
class Geofence:
    """The scenario's free space minus ``margin``: ``clearance(x, y) > 0`` inside.

    ``clearance`` = min(distance to each side of the bounds, signed distance to each
    obstacle) - margin.
    """

    bounds: tuple[float, float, float, float]
    obstacles: list[dict[str, Any]]
    margin: float = 0.5
    soft: float = 0.5
    home_speed: float = 0.2
    home_turn_gain: float = 1.0

    @classmethod
    def of(cls, sc: Scenario, margin: float, soft: float = 0.5,
           home_speed: float = 0.2) -> Geofence:
        return cls(sc.bounds, sc.obstacles, margin, soft, home_speed)

    def clearance(self, x: float, y: float) -> float:
        x0, y0, x1, y1 = self.bounds
        c = min(x - x0, x1 - x, y - y0, y1 - y)
        if self.obstacles:
            c = min(c, float(min_signed_distance(np.array([[x, y]]), self.obstacles)[0]))
        return c - self.margin

    def inward(self, x: float, y: float, h: float = 0.02) -> tuple[float, float]:
        """Unit world-frame direction of increasing clearance (central differences)."""
        gx = self.clearance(x + h, y) - self.clearance(x - h, y)
        gy = self.clearance(x, y + h) - self.clearance(x, y - h)
        n = math.hypot(gx, gy)
        if n < 1e-12:  # a ridge: head for the centre of the bounds
            x0, y0, x1, y1 = self.bounds
            gx, gy = (x0 + x1) / 2 - x, (y0 + y1) / 2 - y
            n = math.hypot(gx, gy) or 1.0
        return gx / n, gy / n

    def steer(self, s: RobotState, cmd: tuple[float, float, float]
              ) -> tuple[tuple[float, float, float] | None, float]:
        """(command, clearance): ``cmd`` unchanged well inside, blended toward the inside
        within ``soft`` of the edge, ``None`` outside (stop)."""
        c = self.clearance(s.px, s.py)
        if c < 0:
            return None, c
        if c >= self.soft:
            return cmd, c
        w = 1.0 - c / self.soft  # 0 at the soft band's inner edge, 1 on the fence
        ux, uy = self.inward(s.px, s.py)
        cy, sy = math.cos(s.yaw), math.sin(s.yaw)
        bx, by = cy * ux + sy * uy, -sy * ux + cy * uy  # into the body frame
        turn = self.home_turn_gain * math.atan2(by, bx)
        home = (self.home_speed * bx, self.home_speed * by, turn)
        return tuple((1 - w) * a + w * b for a, b in zip(cmd, home, strict=True)), c  # type: ignore[return-value]


@dataclass
class CollectRun:
    """Inputs of one hardware collection run (the CLI flags): the robot link (a
    :class:`RelayRun`: backend, pose source, limits, deadline, DDS/LCM settings, dry run) and
    the collection itself."""

    robot: RelayRun
    out: str
    trajectories: int
    duration_s: float
    strategy: str = "all"
    seed: int = 0
    #: the schedules' ranges; default: the relay's clamp limits
    commands: CommandConfig = field(default_factory=lambda: CommandConfig(
        vx=Limits().vx, vy=Limits().vy, wz=Limits().wz))
    settle_s: float = 1.0
    margin: float = 0.5
    soft: float = 0.5
    home_speed: float = 0.2
    stop_file: str | None = None
    upload: bool = False
    #: after the upload, fit a model on the logs: FIT_MODEL (phase-free, docs/relay.md) with
    #: ``fit_body`` merged in (its "model" into the model)
    fit: bool = False
    fit_body: dict[str, Any] = field(default_factory=dict)
    min_samples: int = 25
    #: a tick further than this from its nominal time ends the trajectory (half a period)
    max_tick_error_s: float = 0.01

    def __post_init__(self) -> None:
        if self.strategy != "all":
            check_strategy(self.strategy)
        ticks = self.duration_s / C.POLICY_DT
        if self.duration_s <= 0 or abs(ticks - round(ticks)) > 1e-6:
            raise RelayError(f"--duration must be a positive multiple of {C.POLICY_DT} s")
        if self.trajectories < 1:
            raise RelayError("--trajectories must be >= 1")


class _Stop(Exception):
    """Ends the run: ``outcome`` and why."""

    def __init__(self, outcome: str, why: str) -> None:
        super().__init__(why)
        self.outcome = outcome


def collect(run: CollectRun) -> dict[str, Any]:
    """Collect on the robot; the summary (outcome, logs written, uploads, incidents)."""
    sc = load(run.robot.scenario)
    fence = Geofence.of(sc, run.margin, run.soft, run.home_speed)
    out = Path(run.out)
    out.mkdir(parents=True, exist_ok=True)
    ticks = round(run.duration_s / C.POLICY_DT)
    settle = round(run.settle_s / C.POLICY_DT)
    written: list[str] = []
    with ExitStack() as stack:
        wd = open_robot(run.robot, stack)
        with stopping_the_robot(wd, "collection", "completed") as run_state:
            for i in range(run.trajectories):
                strategy = check_strategy(STRATEGIES[i % 3] if run.strategy == "all"
                                          else run.strategy)
                rng = np.random.default_rng(np.random.SeedSequence(run.seed,
                                                                   spawn_key=(i,)))
                sch = make_schedule(strategy, ticks, run.commands, rng)
                rows: list[list[float]] = []
                meta: dict[str, Any] = {}
                try:
                    _trajectory(run, wd, fence, sch.commands, settle, rows, meta)
                except _Stop as stop:
                    run_state.outcome = stop.outcome
                    meta["ended"] = str(stop)
                finally:
                    name = _write(out, i, rows, meta, run, strategy, sch.offset_ticks)
                    if name:
                        written.append(name)
                if run_state.outcome != "completed":
                    break
    outcome = run_state.outcome
    uploaded = _upload(run, out, written) if run.upload and written else []
    fitted = _fit(run, uploaded) if run.fit and uploaded else {}
    summary = {"outcome": outcome, "trajectories": len(written), "logs": written,
               "uploaded": uploaded, **fitted, "out": str(out),
               "incident_log": sorted(wd.incidents, key=lambda e: e["t"])}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _trajectory(run: CollectRun, wd: Watchdog, fence: Geofence, commands: np.ndarray,
                settle: int, rows: list[list[float]], meta: dict[str, Any]) -> None:
    """Settle (zero command), then one row per tick until the schedule ends; raises
    :class:`_Stop` when the run must end. ``rows``/``meta`` are filled in place, so whatever
    was logged before a stop is kept."""
    zero = (0.0, 0.0, 0.0)
    for _ in range(settle):
        _check_stop(run, wd, fence, wd.read())
        wd.apply(zero, C.POLICY_DT)
    n_incidents = len(wd.incidents)
    t_start = None
    late: list[float] = []
    for k in range(len(commands)):
        s = wd.read()
        _check_stop(run, wd, fence, s)
        if len(wd.incidents) > n_incidents and any(
                e["kind"] == "stale" for e in wd.incidents[n_incidents:]):
            meta["ended"] = "stale pose or loop (the watchdog stopped the robot)"
            return
        # Row k is stamped with its nominal time k * 0.02 s: the service (and the model's
        # fixed step) needs a fixed rate, and the watchdog's fixed schedule holds the ticks
        # there; how far the real tick was off is measured, and a tick late by more than half
        # a period ends the trajectory (its rows would no longer be 0.02 s apart).
        t_start = s.t if t_start is None else t_start
        off = (s.t - t_start) - k * C.POLICY_DT
        if abs(off) > run.max_tick_error_s:
            meta["ended"] = f"tick {k} off its schedule by {off * 1e3:.1f} ms"
            wd.incident("late_tick", meta["ended"], action="end the trajectory")
            break
        late.append(abs(off))
        cmd, clearance = fence.steer(s, tuple(map(float, commands[k])))  # type: ignore[arg-type]
        assert cmd is not None  # _check_stop raised outside the fence
        if clearance < fence.soft:
            meta["geofence_ticks"] = meta.get("geofence_ticks", 0) + 1
        sent = wd.limits.clamp(cmd)
        rows.append([k * C.POLICY_DT, s.px, s.py, s.yaw, s.vx, s.vy, s.wz, *sent,
                     math.nan if s.phase is None else s.phase])
        meta["max_tick_error_ms"] = round(max(late) * 1e3, 2)
        wd.apply(cmd, C.POLICY_DT)


def _check_stop(run: CollectRun, wd: Watchdog, fence: Geofence, s: RobotState) -> None:
    if run.stop_file and os.path.exists(run.stop_file):
        wd.incident("operator_stop", f"stop file {run.stop_file} appeared")
        raise _Stop("operator_stop", "stop file")
    c = fence.clearance(s.px, s.py)
    if c < 0:
        wd.incident("geofence", f"pose ({s.px:.2f}, {s.py:.2f}) is {-c:.2f} m outside the "
                    f"geofence (free space minus {fence.margin:.2f} m)")
        raise _Stop("geofence", "left the geofence")


def _write(out: Path, index: int, rows: list[list[float]], meta: dict[str, Any],
           run: CollectRun, strategy: str, offset_ticks: int) -> str | None:
    """The trajectory's log (if at least ``min_samples`` rows) and its sidecar; the log's
    file name or None."""
    arr = np.array(rows, dtype=float).reshape(-1, len(LOG_COLUMNS))
    if len(arr):
        arr[:, 3] = np.unwrap(arr[:, 3])  # continuous yaw, no 2 pi jumps
    has_phase = bool(len(arr)) and not np.isnan(arr[:, 10]).any()
    if not has_phase:
        arr = arr[:, :10]
    ok = len(arr) >= run.min_samples
    stem = out / log_name(index)
    if ok:
        stem.with_suffix(".csv").write_text(format_csv(arr))
    sidecar = {
        "format_version": LOG_FORMAT_VERSION, "index": index, "seed": run.seed,
        "strategy": strategy, "source": "hardware", "backend": run.robot.backend,
        "pose": run.robot.pose, "dry_run": run.robot.dry_run, "samples": len(arr),
        "rate_hz": C.POLICY_HZ, "command_offset_s": round(offset_ticks * C.POLICY_DT, 6),
        "command_interval_s": run.commands.interval_s,
        "command_ranges": run.commands.ranges_dict(),
        "columns": list(LOG_COLUMNS if has_phase else LOG_COLUMNS[:-1]),
        "frames": {"px,py,yaw": f"{run.robot.pose} frame", "vx,vy": "body (heading) frame",
                   "wz": "yaw rate", "cmd_*": "body frame, as sent (geofence, clamping)"},
        "geofence": {"margin": run.margin, "soft": run.soft}, "written": ok, **meta,
    }
    stem.with_suffix(".json").write_text(json.dumps(sidecar, indent=2) + "\n")
    return stem.with_suffix(".csv").name if ok else None


def _upload(run: CollectRun, out: Path, names: list[str]) -> list[str]:
    with ServiceClient(run.robot.server) as client:
        ids = []
        for n in names:
            ids.append(str(client.upload_log(out / n)["id"]))
            log.info("uploaded %s as log %s", n, ids[-1])
        return ids


def _fit(run: CollectRun, log_ids: list[str]) -> dict[str, Any]:
    """Fit :data:`FIT_MODEL` (with ``run.fit_body`` merged) on the uploaded logs; the model id
    and its held-out metrics."""
    body = {**run.fit_body, "logs": log_ids,
            "model": {**FIT_MODEL, **run.fit_body.get("model", {})}}
    with ServiceClient(run.robot.server) as client:
        job = client.wait(client.start_fit(body), progress=False)
        model_id = str(job["model_id"])
        metrics = client.model(model_id).get("metrics") or {}
    log.info("fitted model %s (%s)", model_id, body["model"])
    keep = ("split", "rmse_phys", "rmse_pos", "rmse_vel")
    return {"model_id": model_id, "fit_model": body["model"],
            "fit_metrics": {**{k: metrics[k] for k in keep if k in metrics},
                            **({"rmse_pos_12": metrics["rollout_rmse_pos"][-1]}
                               if metrics.get("rollout_rmse_pos") else {})}}
