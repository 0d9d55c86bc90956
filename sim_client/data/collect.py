"""Dataset collection: many G1 trajectories under random command schedules (section V-B).

Each trajectory ``i`` of a run with seed ``K`` draws everything random (command offset, command
draws, initial joint noise) from ``SeedSequence(K, spawn_key=(i,))``. Trajectories are simulated
in fixed batches of ``batch_size`` consecutive indices, whatever the number of worker processes,
so a trajectory always shares its batched policy call with the same neighbours and the logs are
byte-identical for any ``--workers``. ``sim_batches`` consecutive batches share one simulator
(:class:`~sim_client.g1.sim.G1StackedSim`: one physics call, fall test and observation per tick
for all their robots, which amortises the per-tick Python over more robots); the policy's
matrix products stay per batch (``BatchedPolicy.row_blocks``) and everything else is per robot
or elementwise, so the logs do not depend on ``sim_batches`` either (tested). A group of
batches is a worker's unit of work.

Per trajectory: reset at the origin facing +x; ``settle_s`` of zero command (the robot starts
from the default pose slightly above the floor and lands); then ``duration_s`` of logging at
50 Hz, one row per policy tick: the state read out at the tick, the command the policy sees at
that tick, and the gait phase of that tick. ``t`` is the simulated time since the reset, so
``phase == (t mod 0.8) / 0.8`` holds in every row.

Falls: the episode ends at the first tick whose read-out is fallen (``constants.FALL_*``).
The log keeps only rows more than ``fall_margin_s`` before that tick, so the falling motion
itself (which starts before the pelvis crosses the height threshold) is not in the data; the
sidecar JSON says ``"fell": true`` with the time.

Progress is counted in robot-seconds simulated (batch size x simulated time, settle included),
reported every :data:`REPORT_TICKS` policy ticks from inside each batch (worker processes add to
a shared counter the parent reads), so a bar moves while the first batches run instead of
jumping by a batch at a time. A batch that ends early (every robot fell) credits the rest, so the
count ends at exactly ``trajectories x (settle_s + duration_s)``.

Output in ``--out``: ``traj_XXXXX.csv`` (columns of ``service.koopman.trajectory``: t, px, py,
yaw, vx, vy, wz, cmd_vx, cmd_vy, cmd_wz, phase; yaw unwrapped, i.e. continuous), a sidecar
``traj_XXXXX.json`` per log, and ``summary.json``.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from sim_client.bags import write_log
from sim_client.data.commands import (
    STRATEGIES,
    CommandConfig,
    Schedule,
    check_strategy,
    make_schedule,
)
from sim_client.data.logformat import LOG_COLUMNS, LOG_FORMAT_VERSION, format_csv, log_name
from sim_client.errors import ConfigError
from sim_client.g1 import constants as C
from sim_client.g1.assets import check, resolve_dir
from sim_client.g1.policy import BatchedPolicy, load_weights
from sim_client.g1.sim import G1Sim, G1StackedSim, readout_of
from sim_client.procs import die_with_parent

#: a batch reports its progress every this many policy ticks (0.5 s of simulated time)
REPORT_TICKS = 25
#: how often (wall seconds) the parent reads the workers' progress counter
POLL_S = 0.1

#: called with robot-seconds simulated since the last call (inside a batch)
Advance = Callable[[float], None]


@dataclass(frozen=True)
class CollectConfig:
    """Settings of one collection run.

    Attributes:
        trajectories: number of trajectories.
        duration_s: logged length of each (a multiple of the 0.02 s policy period).
        strategy: "uniform", "linear", "normal", or "all" (trajectory i uses STRATEGIES[i % 3]).
        seed: run seed K.
        commands: ranges and strategy parameters.
        settle_s: unlogged zero-command time after the reset.
        fall_margin_s: rows dropped before a detected fall.
        init_noise: half-width (rad) of the initial joint-angle noise.
        batch_size: robots per batched policy call (fixed batches: see the module doc).
        sim_batches: consecutive batches simulated together in one simulator (one physics
            call and one read-out for all their robots; the policy's products still per
            batch, so the logs do not depend on it).
        min_samples: shorter logs (after a fall) are not written; the sidecar still is.
    """

    trajectories: int
    duration_s: float
    strategy: str = "all"
    seed: int = 0
    commands: CommandConfig = field(default_factory=CommandConfig)
    settle_s: float = 1.0
    fall_margin_s: float = 0.5
    init_noise: float = 0.02
    batch_size: int = 8
    sim_batches: int = 4
    min_samples: int = 25

    def __post_init__(self) -> None:
        if self.strategy != "all":
            check_strategy(self.strategy)
        if self.trajectories < 0 or self.batch_size < 1 or self.sim_batches < 1:
            raise ConfigError("trajectories must be >= 0, batch_size and sim_batches >= 1")
        for name in ("duration_s", "settle_s", "fall_margin_s"):
            v = getattr(self, name)
            ticks = v / C.POLICY_DT
            if v < 0 or abs(ticks - round(ticks)) > 1e-6:
                raise ConfigError(f"{name} must be a non-negative multiple of {C.POLICY_DT} s")
        if self.duration_s <= 0:
            raise ConfigError("duration_s must be positive")

    def strategy_of(self, index: int) -> str:
        return STRATEGIES[index % len(STRATEGIES)] if self.strategy == "all" else self.strategy

    def to_json(self) -> dict[str, Any]:
        """The settings the data depend on (``sim_batches`` is speed only: left out, so a
        dataset's recorded config, which ``experiments.common`` compares to reuse it, does
        not depend on it; the summary gives it beside ``workers``)."""
        d = asdict(self)
        d.pop("sim_batches")
        d["commands"] = {k: v for k, v in asdict(self.commands).items() if not k.startswith("_")}
        return d


@dataclass
class TrajectoryResult:
    """One simulated trajectory: its log rows (already truncated) and metadata."""

    index: int
    rows: np.ndarray  # (samples, 11) in LOG_COLUMNS order
    meta: dict[str, Any]


def _ticks(seconds: float) -> int:
    return round(seconds / C.POLICY_DT)


def plan(cfg: CollectConfig, index: int) -> tuple[str, Schedule, np.random.SeedSequence]:
    """Strategy, command schedule and reset seed of trajectory ``index`` (deterministic)."""
    ss = np.random.SeedSequence(cfg.seed, spawn_key=(index,))
    cmd_ss, reset_ss = ss.spawn(2)
    strategy = cfg.strategy_of(index)
    rows = _ticks(cfg.duration_s) + 1
    sched = make_schedule(strategy, rows, cfg.commands, np.random.default_rng(cmd_ss))  # type: ignore[arg-type]
    return strategy, sched, reset_ss


def batches(cfg: CollectConfig) -> list[list[int]]:
    """The fixed batches of trajectory indices (independent of the worker count)."""
    n, b = cfg.trajectories, cfg.batch_size
    return [list(range(s, min(s + b, n))) for s in range(0, n, b)]


def groups(cfg: CollectConfig, workers: int = 1) -> list[list[list[int]]]:
    """The batches in groups of at most ``sim_batches`` consecutive ones, one simulator each
    (the unit of work of a worker process): a multiple of ``workers`` groups of near-equal
    size, so no worker is left with a long tail (19 batches, 2 workers, 4 per simulator: 4, 3,
    3, 3, 3, 3, not 4, 4, 4, 4, 3). The logs do not depend on the grouping."""
    bs, w = batches(cfg), max(1, workers)
    if not bs:
        return []
    count = min(len(bs), w * math.ceil(len(bs) / (w * cfg.sim_batches)))
    q, r = divmod(len(bs), count)
    out, s = [], 0
    for g in range(count):
        size = q + (1 if g < r else 0)
        out.append(bs[s : s + size])
        s += size
    return out


def _simulate(sim: G1Sim, sched: np.ndarray, settle: int, rows_n: int,
              advance: Advance | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Run the batch: ``settle`` ticks of zero command, then the schedules (n, rows_n, 3),
    logging every read-out after the settle. Returns the log (n, rows_n, columns; NaN after
    a robot's end) and each robot's first fallen tick (-1: none). ``advance`` gets the
    robot-seconds simulated every REPORT_TICKS steps, and the rest when the batch ends: n x
    (settle + rows_n - 1) ticks in all, whether or not robots fell.

    Per tick only the fall test runs, and the logged ticks keep a snapshot of the read-out's
    inputs (``sim.planar_state()`` and the step counters); the read-out of all logged ticks
    is one vectorised :func:`~sim_client.g1.sim.readout_of` at the end (the same elementwise
    arithmetic as a read-out per tick, so the same numbers)."""
    n = sim.n
    total = settle + rows_n
    reported = 0  # steps credited to ``advance``

    def credit(steps: int) -> None:
        nonlocal reported
        if advance is not None and steps > reported:
            advance(n * (steps - reported) * C.POLICY_DT)
            reported = steps

    zero = np.zeros((n, 3))
    q_at = np.empty((rows_n, n, 7))  # qpos[:, :7] at each logged tick
    v_at = np.empty((rows_n, n, 6))  # qvel[:, :6]
    steps_at = np.empty((rows_n, n), dtype=np.int64)
    logged = 0
    fall_tick = np.full(n, -1, dtype=np.int64)  # tick index of the first fallen read-out
    for k in range(total):
        newly = sim.active & sim.fallen()
        if newly.any():
            fall_tick[newly] = k
            sim.active[newly] = False
        if not sim.active.any():
            break
        cmd = zero if k < settle else sched[:, k - settle]
        if k >= settle:
            q_at[logged], v_at[logged] = sim.planar_state()
            steps_at[logged] = sim.steps
            logged += 1
        if k == total - 1:
            break  # the last row is a read-out only
        sim.step(cmd)
        if (k + 1) % REPORT_TICKS == 0:
            credit(k + 1)
    credit(total - 1)
    log = np.full((n, rows_n, len(LOG_COLUMNS)), np.nan)
    if logged:
        r = readout_of(q_at[:logged].reshape(-1, 7), v_at[:logged].reshape(-1, 6),
                       steps_at[:logged].reshape(-1))
        cols = np.column_stack([r.t, r.px, r.py, r.yaw, r.vx, r.vy, r.wz])
        log[:, :logged, 0:7] = cols.reshape(logged, n, 7).transpose(1, 0, 2)
        log[:, :logged, 7:10] = sched[:, :logged]
        log[:, :logged, 10] = r.phase.reshape(logged, n).T
    return log, fall_tick


def _meta(cfg: CollectConfig, index: int, strategy: str, sched: Schedule, fall_tick: int,
          keep: int, settle: int, total: int) -> dict[str, Any]:
    """The sidecar JSON of one trajectory."""
    fell = fall_tick >= 0
    return {
        "format_version": LOG_FORMAT_VERSION,
        "index": int(index),
        "seed": int(cfg.seed),
        "strategy": strategy,
        "fell": fell,
        "fall_time_s": round(float(fall_tick) * C.POLICY_DT, 6) if fell else None,
        "fell_during_settle": bool(fell and fall_tick < settle),
        "samples": int(keep),
        "rate_hz": C.POLICY_HZ,
        "t0_s": cfg.settle_s,
        "logged_s": round(max(keep - 1, 0) * C.POLICY_DT, 6),
        "simulated_s": round((fall_tick if fell else total - 1) * C.POLICY_DT, 6),
        "command_offset_s": round(sched.offset_ticks * C.POLICY_DT, 6),
        "command_interval_s": cfg.commands.interval_s,
        "command_ranges": cfg.commands.ranges_dict(),
        "columns": list(LOG_COLUMNS),
        "frames": {
            "px,py,yaw": "world",
            "vx,vy": "heading (yaw-only) frame",
            "wz": "world z angular velocity (yaw rate)",
            "cmd_*": "body frame",
        },
        "written": keep >= cfg.min_samples,
    }


def simulate_batch(
    indices: Sequence[int],
    cfg: CollectConfig,
    assets_dir: str | os.PathLike[str] | None = None,
    policy_weights: dict[str, np.ndarray] | None = None,
    advance: Advance | None = None,
) -> list[TrajectoryResult]:
    """Simulate the trajectories ``indices`` together in one batched simulator; ``advance``
    gets the robot-seconds simulated as the batch runs (see :func:`_simulate`)."""
    return simulate_group([list(indices)], cfg, assets_dir, policy_weights, advance)


def simulate_group(
    group: Sequence[Sequence[int]],
    cfg: CollectConfig,
    assets_dir: str | os.PathLike[str] | None = None,
    policy_weights: dict[str, np.ndarray] | None = None,
    advance: Advance | None = None,
) -> list[TrajectoryResult]:
    """Simulate the batches ``group`` (lists of trajectory indices) in one simulator: one
    physics call and one read-out per tick for all their robots, the policy's matrix products
    per batch (``BatchedPolicy.row_blocks``), so every trajectory gets the numbers of its batch
    simulated alone (the physics and every other step are per robot or elementwise)."""
    indices = [i for b in group for i in b]
    n = len(indices)
    policy = (BatchedPolicy.from_state_dict(policy_weights, n) if policy_weights
              else BatchedPolicy.from_file(resolve_dir(assets_dir) / C.POLICY_FILE, n))
    policy.row_blocks = tuple(len(b) for b in group)
    sim = G1StackedSim(n, assets_dir, policy=policy, init_noise=cfg.init_noise)
    plans = [plan(cfg, i) for i in indices]
    for j, (_, _, reset_ss) in enumerate(plans):
        sim.reset(j, reset_ss)
    settle, rows_n = _ticks(cfg.settle_s), _ticks(cfg.duration_s) + 1
    sched = np.stack([p[1].commands for p in plans])  # (n, rows_n, 3)
    log, fall_tick = _simulate(sim, sched, settle, rows_n, advance)

    out = []
    margin = _ticks(cfg.fall_margin_s)
    for j, idx in enumerate(indices):
        strategy, sch, _ = plans[j]
        tick = int(fall_tick[j])
        keep = rows_n if tick < 0 else max(0, tick - settle - margin)
        rows = log[j, :keep].copy()
        if keep:
            rows[:, 3] = np.unwrap(rows[:, 3])  # continuous yaw, no 2 pi jumps
        meta = _meta(cfg, idx, strategy, sch, tick, keep, settle, settle + rows_n)
        out.append(TrajectoryResult(index=int(idx), rows=rows, meta=meta))
    return out


LOG_FORMATS = ("csv", "mcap")


def write_result(out_dir: Path, res: TrajectoryResult, log_format: str = "csv") -> None:
    """Write ``traj_XXXXX.csv`` (or ``.mcap``, a ROS 2 bag: :func:`sim_client.bags.write_log`;
    if long enough) and ``traj_XXXXX.json``."""
    stem = out_dir / log_name(res.index)
    if res.meta["written"] and log_format == "mcap":
        write_log(stem.with_suffix(".mcap"), dict(zip(LOG_COLUMNS, res.rows.T, strict=True)))
    elif res.meta["written"]:
        _write_atomic(stem.with_suffix(".csv"), format_csv(res.rows))
    _write_atomic(stem.with_suffix(".json"), json.dumps(res.meta, indent=2) + "\n")


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


# --- worker processes -------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _worker_init(cfg: CollectConfig, assets_dir: str, weights: dict[str, np.ndarray],
                 done: Any, parent_pid: int) -> None:
    die_with_parent(parent_pid)
    _WORKER.update(cfg=cfg, assets_dir=assets_dir, weights=weights, done=done)


def _worker_advance(robot_s: float) -> None:
    done = _WORKER["done"]  # a multiprocessing.Value("d") shared by the pool
    with done.get_lock():
        done.value += robot_s


def _worker_run(group: list[list[int]]) -> list[TrajectoryResult]:
    return simulate_group(group, _WORKER["cfg"], _WORKER["assets_dir"], _WORKER["weights"],
                          advance=_worker_advance)


def _policy_weights(assets_dir: Path) -> dict[str, np.ndarray]:
    """The policy's weights as numpy arrays, loaded once in the parent (only it imports torch)."""
    return load_weights(assets_dir / C.POLICY_FILE)


def total_robot_seconds(cfg: CollectConfig) -> float:
    """What a run simulates in all: every trajectory's settle and logged time."""
    return cfg.trajectories * (_ticks(cfg.settle_s) + _ticks(cfg.duration_s)) * C.POLICY_DT


def iter_results(
    cfg: CollectConfig, assets_dir: Path, workers: int = 1,
    progress: Callable[[float], None] | None = None,
) -> Iterator[TrajectoryResult]:
    """Yield every trajectory's result (batch order with 1 worker, completion order otherwise).

    ``progress`` is called in this process with the robot-seconds simulated so far (never
    decreasing, ending at :func:`total_robot_seconds`) while the batches run.
    """
    weights = _policy_weights(assets_dir)
    work = groups(cfg, workers)
    if workers <= 1:
        done = 0.0

        def advance(robot_s: float) -> None:
            nonlocal done
            done += robot_s
            if progress is not None:
                progress(done)

        for b in work:
            # One BLAS thread, as in a worker process (below): a threaded dgemm on the policy's
            # (batch x 256) products costs more in wake-ups than it gains (measured with
            # benchmarks/bench_collect.py: at batch 32, 0.48 of the physics-only throughput
            # with 2 BLAS threads against 0.92 with one). Not held across the yields.
            with threadpool_limits(1):
                results = simulate_group(b, cfg, assets_dir, weights, advance=advance)
            yield from results
        return
    # One BLAS/OpenMP thread per worker: the workers are the parallelism; oversubscribing two
    # cores with threaded BLAS only slows the tiny matmuls down. Children inherit os.environ.
    thread_vars = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    saved = {k: os.environ.get(k) for k in thread_vars}
    for k in saved:
        os.environ[k] = "1"
    try:
        ctx = mp.get_context("spawn")
        counter = ctx.Value("d", 0.0)
        with ctx.Pool(workers, _worker_init, (cfg, str(assets_dir), weights, counter,
                                                     os.getpid())) as pool:
            yield from _gather(pool.imap_unordered(_worker_run, work), counter, progress)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _gather(results: Any, counter: Any, progress: Callable[[float], None] | None
            ) -> Iterator[TrajectoryResult]:
    """The batches' results as they complete, reading the workers' counter every POLL_S
    seconds meanwhile (only increases are reported)."""
    last = 0.0

    def report() -> None:
        nonlocal last
        with counter.get_lock():
            value = float(counter.value)
        if progress is not None and value > last:
            last = value
            progress(value)

    while True:
        try:
            batch = results.next(timeout=POLL_S)
        except mp.TimeoutError:
            report()
            continue
        except StopIteration:
            report()
            return
        report()
        yield from batch


def collect(
    cfg: CollectConfig,
    out_dir: str | os.PathLike[str],
    assets_dir: str | os.PathLike[str] | None = None,
    workers: int = 1,
    progress: bool = True,
    log_format: str = "csv",
    on_progress: Callable[[float, float], None] | None = None,
) -> dict[str, Any]:
    """Run the collection, write logs (``log_format``: csv, or mcap for ROS 2 bags) + sidecars
    + ``summary.json``; return the summary. The bar (``progress``) and ``on_progress(done,
    total)`` count robot-seconds simulated (see the module doc).

    The real-time factor is simulated robot-seconds (settle included, up to a fall) per wall
    second of the whole run (process start-up included).
    """
    from tqdm import tqdm

    assets = check(assets_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    metas: list[dict[str, Any]] = []
    total = total_robot_seconds(cfg)
    bar = tqdm(total=round(total, 6), unit="robot-s", disable=not progress, desc="collect",
               bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} robot-s [{elapsed}<{remaining}"
               "{postfix}]")

    def advanced(done: float) -> None:
        bar.update(min(done, total) - bar.n)
        if on_progress is not None:
            on_progress(done, total)

    try:
        for res in iter_results(cfg, assets, workers, advanced):
            write_result(out, res, log_format)
            metas.append(res.meta)
            bar.set_postfix(trajectories=f"{len(metas)}/{cfg.trajectories}",
                            falls=sum(m["fell"] for m in metas))
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    metas.sort(key=lambda m: m["index"])
    summary = summarize(cfg, metas, wall, workers)
    _write_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def summarize(
    cfg: CollectConfig, metas: list[dict[str, Any]], wall_s: float, workers: int
) -> dict[str, Any]:
    """Counts, falls, fall rate (per trajectory and per simulated hour), timing."""
    sim_s = sum(m["simulated_s"] for m in metas)
    falls = sum(m["fell"] for m in metas)
    by_strategy = {}
    for s in sorted({m["strategy"] for m in metas}):
        ms = [m for m in metas if m["strategy"] == s]
        by_strategy[s] = {"trajectories": len(ms), "falls": sum(m["fell"] for m in ms)}
    return {
        "trajectories": len(metas),
        "logs_written": sum(m["written"] for m in metas),
        "falls": falls,
        "fall_rate": falls / len(metas) if metas else 0.0,
        "falls_per_hour": falls / (sim_s / 3600.0) if sim_s else 0.0,
        "fell_indices": [m["index"] for m in metas if m["fell"]],
        "by_strategy": by_strategy,
        "logged_s": round(sum(m["logged_s"] for m in metas), 6),
        "simulated_robot_s": round(sim_s, 6),
        "wall_s": wall_s,
        "real_time_factor": sim_s / wall_s if wall_s > 0 else None,
        "workers": workers,
        "sim_batches": cfg.sim_batches,
        "config": cfg.to_json(),
    }
