"""Collection end to end: logs in the service's format, same seed same bytes, falls truncated,
progress in robot-seconds reported inside batches (the ``sim`` tests need the G1 assets)."""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_client.cli import main
from sim_client.data import collect as collect_module
from sim_client.data.collect import (
    LOG_COLUMNS,
    CollectConfig,
    collect,
    simulate_batch,
    total_robot_seconds,
)
from sim_client.g1 import constants as C
from sim_client.g1.policy import BatchedPolicy
from sim_client.g1.sim import G1BatchSim, G1Sim, G1StackedSim

ARGS = [
    "--trajectories",
    "4",
    "--duration",
    "3",
    "--strategy",
    "all",
    "--seed",
    "5",
    "--batch-size",
    "2",
    "--sim-batches",
    "1",
    "--no-progress",
]


#: the run of ARGS as a config (the 2-worker run calls collect() to watch its progress)
CONFIG = CollectConfig(trajectories=4, duration_s=3.0, strategy="all", seed=5, batch_size=2,
                       sim_batches=1)  # two units of work for the two workers
PROGRESS: list[tuple[float, float]] = []  # (done, total) of the 2-worker run


@pytest.fixture(scope="module")
def collected(assets_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """The same small run with 1 worker (through the CLI) and with 2 worker processes."""
    out = {1: tmp_path_factory.mktemp("w1"), 2: tmp_path_factory.mktemp("w2")}
    rc = main(["collect", "--out", str(out[1]), "--workers", "1", "--assets", str(assets_dir),
               *ARGS])
    assert rc == 0
    PROGRESS.clear()
    collect(CONFIG, out[2], assets_dir, workers=2, progress=False,
            on_progress=lambda done, total: PROGRESS.append((done, total)))
    return out


@pytest.mark.sim
def test_progress_of_a_run_counts_robot_seconds_to_the_end(collected: dict[int, Path]) -> None:
    assert total_robot_seconds(CONFIG) == pytest.approx(4 * (1 + 3))  # settle 1 s + 3 s
    done = [d for d, _ in PROGRESS]
    assert done == sorted(done) and done[-1] == pytest.approx(16.0)
    assert all(t == pytest.approx(16.0) for _, t in PROGRESS)


@pytest.mark.sim
def test_progress_is_reported_inside_a_batch(assets_dir: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """Every 25 policy ticks (0.5 s of simulated time), not when the batch is done; a batch
    whose robots all fell early credits the rest at its end."""
    cfg = CollectConfig(trajectories=2, duration_s=1.0, settle_s=0.5, seed=0)
    steps: list[float] = []
    simulate_batch([0, 1], cfg, assets_dir, advance=steps.append)
    # 2 robots x 25 ticks x 0.02 s, three times: 0.5 s settle + 1.0 s logged = 75 ticks
    assert steps == [pytest.approx(1.0)] * 3

    real_fallen = G1StackedSim.fallen

    def fallen(self: G1StackedSim) -> Any:
        # both robots "fall" at 0.6 s: the loop ends early
        return real_fallen(self) | (self.steps * C.SIM_DT >= 0.6 - 1e-9)

    monkeypatch.setattr(G1StackedSim, "fallen", fallen)
    steps.clear()
    simulate_batch([0, 1], cfg, assets_dir, advance=steps.append)
    assert steps[0] == pytest.approx(1.0) and len(steps) == 2
    assert sum(steps) == pytest.approx(3.0)  # the remaining 2 robot-s, credited at the end


@pytest.mark.sim
def test_same_seed_same_bytes_for_any_worker_count(collected: dict[int, Path]) -> None:
    a, b = collected[1], collected[2]
    names = sorted(p.name for p in a.glob("traj_*"))
    assert names == sorted(p.name for p in b.glob("traj_*")) and len(names) == 8
    for n in names:
        assert (a / n).read_bytes() == (b / n).read_bytes(), n


@pytest.mark.sim
def test_batches_simulated_together_give_each_batch_its_own_numbers(
    assets_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """sim_batches changes only how many batches share a simulator: 7 trajectories in batches
    of 3 (the last one of 1), simulated one batch, two and three batches at a time, with robot
    4 falling at 1.2 s: the same rows and sidecars."""

    class Falling(G1StackedSim):
        """Trajectory 4 (known by its reset seed) "falls" at 1.2 s, wherever its row is."""

        def reset(self, i: int, seed: Any = 0, *args: Any) -> None:
            super().reset(i, seed, *args)
            self.__dict__.setdefault("traj", {})[i] = seed.spawn_key[0]

        def fallen(self) -> Any:
            f = super().fallen()
            for row, traj in self.__dict__["traj"].items():
                if traj == 4:
                    f[row] |= self.steps[row] * C.SIM_DT >= 1.2 - 1e-9
            return f

    monkeypatch.setattr(collect_module, "G1StackedSim", Falling)
    out = {}
    for g in (1, 2, 3):
        cfg = CollectConfig(trajectories=7, duration_s=1.5, seed=9, settle_s=0.2, batch_size=3,
                            sim_batches=g, fall_margin_s=0.2, min_samples=1)
        weights = collect_module._policy_weights(assets_dir)
        res = [r for grp in collect_module.groups(cfg)
               for r in collect_module.simulate_group(grp, cfg, assets_dir, weights)]
        out[g] = sorted(res, key=lambda r: r.index)
    assert out[1][4].meta["fell"] and not out[1][3].meta["fell"]
    for g in (2, 3):
        for a, b in zip(out[1], out[g], strict=True):
            np.testing.assert_array_equal(b.rows, a.rows)
            assert b.meta == a.meta


#: sha256 over the names and bytes of the traj_* files of the ARGS run, computed with main's
#: collector at 61f0441 (one MjData per robot, a read-out per tick) before the stacked one
MAIN_DIGEST_OF_ARGS_RUN = "eed823e7069599c6289b659726c37e65a80f0e52818af29712cf9a54e334b571"


@pytest.mark.sim
def test_logs_are_the_bytes_of_mains_collector(collected: dict[int, Path]) -> None:
    h = hashlib.sha256()
    for p in sorted(collected[1].glob("traj_*")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    assert h.hexdigest() == MAIN_DIGEST_OF_ARGS_RUN


def _simulate_per_tick(sim: G1Sim, sched: np.ndarray, settle: int,
                       rows_n: int) -> tuple[np.ndarray, np.ndarray]:
    """main's collector loop before the stacked simulator: a full read-out every tick."""
    n = sim.n
    zero = np.zeros((n, 3))
    log = np.full((n, rows_n, len(LOG_COLUMNS)), np.nan)
    fall_tick = np.full(n, -1, dtype=np.int64)
    for k in range(settle + rows_n):
        r = sim.readout()
        newly = sim.active & r.fallen
        if newly.any():
            fall_tick[newly] = k
            sim.active[newly] = False
        if not sim.active.any():
            break
        cmd = zero if k < settle else sched[:, k - settle]
        if k >= settle:
            log[:, k - settle] = np.column_stack(
                [r.t, r.px, r.py, r.yaw, r.vx, r.vy, r.wz, cmd, r.phase])
        if k == settle + rows_n - 1:
            break
        sim.step(cmd)
    return log, fall_tick


@pytest.mark.sim
@pytest.mark.parametrize("fall_s", [None, 1.5, 0.3])
def test_stacked_collector_loop_equals_the_per_tick_one(
    assets_dir: Path, monkeypatch: pytest.MonkeyPatch, fall_s: float | None
) -> None:
    """The new loop (G1StackedSim, read-out vectorised at the end) against main's (a
    G1BatchSim, read-out per tick) on the same batch: the same log to the bit, NaN where
    unlogged, and the same fall ticks; with a forced fall of one robot at 1.5 s, and of all
    at 0.3 s (during the settle: the loop ends before logging)."""
    cfg = CollectConfig(trajectories=3, duration_s=2.0, seed=3, settle_s=0.4)
    plans = [collect_module.plan(cfg, i) for i in range(3)]
    sched = np.stack([p[1].commands for p in plans])
    settle, rows_n = 20, 101
    weights = collect_module._policy_weights(assets_dir)
    out = []
    for cls in (G1BatchSim, G1StackedSim):
        sim = cls(3, assets_dir, policy=BatchedPolicy.from_state_dict(weights, 3),
                  init_noise=cfg.init_noise)
        for j, p in enumerate(plans):
            sim.reset(j, p[2])
        if fall_s is not None:
            real = cls.readout

            def readout(self: Any, real: Any = real) -> Any:
                r = real(self)
                who = slice(0, 1) if fall_s > 1.0 else slice(None)
                r.fallen[who] |= r.t[who] >= fall_s - 1e-9
                return r

            monkeypatch.setattr(cls, "readout", readout)
            if cls is G1StackedSim:
                monkeypatch.setattr(cls, "fallen", lambda self: self.readout().fallen)
        run = (_simulate_per_tick if cls is G1BatchSim else collect_module._simulate)
        out.append(run(sim, sched, settle, rows_n))
    (log_a, fall_a), (log_b, fall_b) = out
    np.testing.assert_array_equal(log_b, log_a)
    np.testing.assert_array_equal(fall_b, fall_a)
    if fall_s == 1.5:
        assert fall_a[0] == 75 and (fall_a[1:] == -1).all()
        assert np.isfinite(log_a[1]).all()


@pytest.mark.sim
def test_logs_pass_the_service_validation(collected: dict[int, Path]) -> None:
    from service.logs import parse_log

    d = collected[1]
    cfg_ranges = json.loads((d / "summary.json").read_text())["config"]["commands"]
    for csv in sorted(d.glob("traj_*.csv")):
        traj = parse_log(csv.read_bytes(), csv.name, max_samples=100_000)
        assert traj.has_phase and abs(traj.rate_hz - C.POLICY_HZ) < 1e-6
        assert traj.samples == round(3.0 / C.POLICY_DT) + 1
        # The log's own invariants: t is simulated time, phase its gait clock.
        assert traj.phase is not None
        steps = np.rint(traj.t / C.SIM_DT).astype(np.int64)
        np.testing.assert_allclose(traj.t, steps * C.SIM_DT, atol=1e-9)
        np.testing.assert_allclose(
            traj.phase, (steps % C.PHASE_PERIOD_STEPS) / C.PHASE_PERIOD_STEPS, atol=1e-9
        )
        assert np.all(np.abs(np.diff(traj.state[:, 2])) < np.pi)  # yaw unwrapped
        for j, key in enumerate(("vx", "vy", "wz")):
            lo, hi = cfg_ranges[key]
            assert np.all(traj.command[:, j] >= lo) and np.all(traj.command[:, j] <= hi)
        meta = json.loads(csv.with_suffix(".json").read_text())
        assert meta["columns"] == list(LOG_COLUMNS) and meta["fell"] is False
        assert csv.read_text().splitlines()[0] == ",".join(LOG_COLUMNS)


@pytest.mark.sim
def test_summary(collected: dict[int, Path]) -> None:
    s = json.loads((collected[2] / "summary.json").read_text())
    assert s["trajectories"] == 4 and s["falls"] == 0 and s["fall_rate"] == 0.0
    assert s["by_strategy"] == {
        k: {"trajectories": v, "falls": 0}
        for k, v in {"linear": 1, "normal": 1, "uniform": 2}.items()
    }
    assert s["real_time_factor"] > 0 and s["workers"] == 2
    # speed-only settings beside the config, which holds what the data depend on (a dataset
    # is reused when its config matches: experiments.common.collected_dataset)
    assert s["sim_batches"] == 1 and "sim_batches" not in s["config"]


@pytest.mark.sim
def test_fall_ends_the_episode_and_truncates_the_log(
    assets_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Force a fall (threshold just under the walking height) on one robot of the batch."""
    cfg = CollectConfig(
        trajectories=2, duration_s=4.0, seed=0, settle_s=0.2, fall_margin_s=0.2, min_samples=1
    )
    normal = simulate_batch([0, 1], cfg, assets_dir)
    assert not any(r.meta["fell"] for r in normal)

    real_fallen = G1StackedSim.fallen

    def fallen(self: G1StackedSim) -> Any:
        f = real_fallen(self)
        # Robot 0 "falls" once its clock passes 2.0 s; robot 1 never.
        f[0] |= self.steps[0] * C.SIM_DT >= 2.0 - 1e-9
        return f

    monkeypatch.setattr(G1StackedSim, "fallen", fallen)
    res = simulate_batch([0, 1], cfg, assets_dir)
    fell, ok = res[0], res[1]
    assert fell.meta["fell"] and fell.meta["fall_time_s"] == pytest.approx(2.0)
    # Rows stop fall_margin_s before the fall tick; nothing at or after it.
    assert fell.rows[-1, 0] == pytest.approx(2.0 - 0.2 - C.POLICY_DT)
    np.testing.assert_array_equal(fell.rows, normal[0].rows[: len(fell.rows)])
    # The other robot of the batch is unaffected by its neighbour's episode ending.
    assert not ok.meta["fell"]
    np.testing.assert_array_equal(ok.rows, normal[1].rows)


class _Results:
    """A pool's ``imap_unordered`` iterator stand-in: two timeouts while the workers' counter
    grows, then one batch, then the end."""

    def __init__(self, counter: Any) -> None:
        self.counter = counter
        self.calls = 0

    def next(self, timeout: float) -> list[str]:
        self.calls += 1
        if self.calls <= 2:
            self.counter.value += 1.5
            raise mp.TimeoutError
        if self.calls == 3:
            self.counter.value += 1.0
            return ["a", "b"]
        raise StopIteration


def test_the_parent_reports_the_workers_counter_between_results() -> None:
    counter = mp.get_context("spawn").Value("d", 0.0)
    seen: list[float] = []
    got = list(collect_module._gather(_Results(counter), counter, seen.append))
    assert got == ["a", "b"]
    assert seen == [1.5, 3.0, 4.0]  # read on each timeout, before the first batch came back


@pytest.mark.parametrize(("n", "batch", "per_sim", "workers"),
                         [(150, 8, 4, 1), (150, 8, 4, 2), (64, 8, 4, 2), (17, 2, 3, 3),
                          (5, 8, 4, 2), (0, 8, 4, 1)])
def test_groups_cover_the_batches_in_order_and_balance_the_workers(
    n: int, batch: int, per_sim: int, workers: int
) -> None:
    cfg = CollectConfig(trajectories=n, duration_s=1.0, batch_size=batch, sim_batches=per_sim)
    gs = collect_module.groups(cfg, workers)
    assert [b for g in gs for b in g] == collect_module.batches(cfg)  # the same fixed batches
    sizes = [len(g) for g in gs]
    assert all(1 <= s <= per_sim for s in sizes)
    assert not sizes or max(sizes) - min(sizes) <= 1
    nb = len(collect_module.batches(cfg))
    if nb >= workers:
        assert len(gs) % workers == 0
