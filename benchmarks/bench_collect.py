"""Real-time factor of G1 data collection, and the paper-size dataset's wall time.

RTF = simulated robot-seconds per wall second of a whole ``sim_client.data.collect.collect`` run
(worker start-up, policy loading and CSV writing included). Each case runs ``workers x
batch_size`` trajectories so every worker gets exactly one batch. The extrapolation to the
paper's dataset (section V-B: 150 trajectories x 150 s at 50 Hz, plus our 1 s settle each) is
``robot_seconds / RTF`` of the best case.

Physics-only baseline (issue 16; same model, same process, same core, same run): one batch is
simulated by the collector's own loop (``_simulate`` on a ``G1StackedSim``: read-out,
observation, batched policy, one ``mujoco.batch`` call of 10 engine-PD physics steps per tick),
recording every robot's actuator targets and active mask; then the same physics is replayed
from the same initial states without the policy, (a) as a Python loop of ``mj_step(nstep=10)``
per robot and tick (one ``MjData`` each: the issue's baseline), (b) through the same
``mujoco.batch.Batch.step`` call the collector makes, and (c) through MuJoCo's ``rollout``
module (C threads, one thread per worker, open-loop controls, every physics step's state
recorded). Each replay reaches the same final states (checked), so ``physics-only time /
collector time`` is the share of the collector's time that is physics; the rest is split into
the policy, and read-out + observation + Python (timed inside the same run). The fractions are
given in wall time and in this thread's CPU time (``time.thread_time``: the same ratio, less
disturbed by other jobs on shared cores). ``--repeats``
runs the whole set that many times interleaved; the fractions reported are the medians of the
per-repeat ratios.

``--baseline-batch`` is the robots per simulator (``batch_size x sim_batches`` in the
collector), the policy's products per ``--policy-batch`` rows as the collector computes them.

Usage::

    KOOPNAV_G1_ASSETS=../shared/g1 python benchmarks/bench_collect.py out.json \
        [--duration 20] [--workers 1 2] [--batch-sizes 4 8 16] [--baseline-batch 8] \
        [--repeats 3] [--baseline-only]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

PAPER_TRAJECTORIES = 150
PAPER_DURATION_S = 150.0
TARGET_WALL_S = 600.0
# Run as a script from a checkout: make the repo's packages importable without an install.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from sim_client.data import collect as collect_mod  # noqa: E402
from sim_client.data.collect import CollectConfig, collect  # noqa: E402


def _collector_run(batch_size: int, duration_s: float, assets: str | None,
                   policy_batch: int = 8) -> dict:
    """``batch_size`` robots in one simulator through the collector's loop, timed, recording
    the physics' inputs; the policy's products per ``policy_batch`` rows, as the collector
    computes them (``CollectConfig.batch_size``; ``sim_batches`` of them share a simulator)."""
    import mujoco

    from sim_client.g1 import constants as C
    from sim_client.g1.assets import resolve_dir
    from sim_client.g1.policy import BatchedPolicy
    from sim_client.g1.sim import G1StackedSim

    cfg = CollectConfig(trajectories=batch_size, duration_s=duration_s, strategy="all",
                        seed=123, batch_size=batch_size)
    weights = collect_mod._policy_weights(resolve_dir(assets))
    n = batch_size
    policy = BatchedPolicy.from_state_dict(weights, n)
    blocks = [min(policy_batch, n - s) for s in range(0, n, policy_batch)]
    policy.row_blocks = tuple(blocks)
    sim = G1StackedSim(n, assets, policy=policy, init_noise=cfg.init_noise)
    plans = [collect_mod.plan(cfg, i) for i in range(n)]
    for j, (_, _, reset_ss) in enumerate(plans):
        sim.reset(j, reset_ss)
    m = sim.model
    init = sim.batch.state.copy()  # mjSTATE_INTEGRATION rows
    ctrls: list[np.ndarray] = []
    actives: list[np.ndarray] = []
    parts = {"policy": 0.0, "readout": 0.0, "observation": 0.0}

    def timed(name: str, fn):
        def call(*a):
            t = time.perf_counter()
            out = fn(*a)
            parts[name] += time.perf_counter() - t
            return out

        return call

    sim.policy = timed("policy", sim.policy)
    step = sim.step

    def recording_step(command: np.ndarray) -> None:
        actives.append(sim.active.copy())
        step(command)
        ctrls.append(sim.ctrl.copy())

    sim.step = recording_step  # type: ignore[method-assign]
    sim.readout = timed("readout", sim.readout)  # type: ignore[method-assign]
    sim.observation = timed("observation", sim.observation)  # type: ignore[method-assign]
    settle, rows_n = collect_mod._ticks(cfg.settle_s), collect_mod._ticks(cfg.duration_s) + 1
    sched = np.stack([p[1].commands for p in plans])
    t0, c0 = time.perf_counter(), time.thread_time()
    collect_mod._simulate(sim, sched, settle, rows_n)
    loop_s, loop_cpu = time.perf_counter() - t0, time.thread_time() - c0
    # the recording itself (two copies per tick) is not the collector's: time it and take it off
    t0, c0 = time.perf_counter(), time.thread_time()
    for _ in range(len(ctrls)):
        actives.append(sim.active.copy())
        ctrls.append(sim.ctrl.copy())
    loop_s -= time.perf_counter() - t0
    loop_cpu -= time.thread_time() - c0
    k = len(ctrls) // 2
    U, act = np.stack(ctrls[:k], axis=1), np.stack(actives[:k], axis=1)  # (n, ticks, nu)
    return {"model": m, "init": init, "U": U, "act": act, "loop_s": loop_s, "loop_cpu_s": loop_cpu,
            "parts": parts,
            "final": np.concatenate([sim.qpos, sim.qvel], axis=1),
            "robot_s": float(act.sum()) * C.POLICY_DT, "n": n,
            "decimation": C.DECIMATION, "mujoco": mujoco}


def _replays(run: dict, threads: list[int]) -> dict:
    """The same physics without the policy: (a) mj_step loop, (b) batch, (c) rollout."""
    mujoco, m, init, U, act = run["mujoco"], run["model"], run["init"], run["U"], run["act"]
    n, dec, final = run["n"], run["decimation"], run["final"]
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    ticks = U.shape[1]
    out: dict = {}
    # (a) a Python loop of mj_step(nstep=10) over one MjData per robot
    datas = [mujoco.MjData(m) for _ in range(n)]
    for j, d in enumerate(datas):
        mujoco.mj_setState(m, d, init[j], spec)
    t0, c0 = time.perf_counter(), time.thread_time()
    for k in range(ticks):
        for j, d in enumerate(datas):
            if act[j, k]:
                d.ctrl[:] = U[j, k]
                mujoco.mj_step(m, d, nstep=dec)
    out["mj_step_loop_s"] = time.perf_counter() - t0
    out["mj_step_loop_cpu_s"] = time.thread_time() - c0
    replay = np.stack([np.concatenate([d.qpos, d.qvel]) for d in datas])
    out["mj_step_loop_max_abs_state_diff"] = float(np.max(np.abs(replay - final)))
    # (b) the collector's own physics call, mujoco.batch.Batch.step, without the policy
    from mujoco import batch

    b = batch.Batch(m, n, nthread=1)
    b.state[:] = init
    ctrl = b.bind("ctrl")
    every = np.arange(n)
    t0, c0 = time.perf_counter(), time.thread_time()
    for k in range(ticks):
        a = act[:, k]
        if a.all():
            ctrl[:] = U[:, k]
            b.step(nstep=dec)
        else:
            ids = every[a]
            ctrl[ids] = U[ids, k]
            b.step(ids, nstep=dec)
    out["batch_step_s"] = time.perf_counter() - t0
    out["batch_step_cpu_s"] = time.thread_time() - c0
    q = np.concatenate([b.bind("qpos"), b.bind("qvel")], axis=1)
    out["batch_max_abs_state_diff"] = float(np.max(np.abs(q - final)))
    # (c) MuJoCo's rollout module: controls per physics step (each tick's target held 10 steps)
    out["rollout"] = {}
    if act.all():
        from mujoco import rollout

        full = mujoco.mjtState.mjSTATE_FULLPHYSICS
        init_full = np.empty((n, mujoco.mj_stateSize(m, full)))
        d = mujoco.MjData(m)
        for j in range(n):
            mujoco.mj_setState(m, d, init[j], spec)
            mujoco.mj_getState(m, d, init_full[j], full)
        control = np.repeat(U, dec, axis=1)
        for nt in threads:
            rd = [mujoco.MjData(m) for _ in range(nt)]
            rollout.rollout(m, rd, init_full, control[:, :10])  # warm-up: pool, allocations
            t0 = time.perf_counter()
            state, _ = rollout.rollout(m, rd, init_full, control)
            sec = time.perf_counter() - t0
            q = np.empty((n, m.nq + m.nv))
            for j in range(n):
                mujoco.mj_setState(m, d, state[j, -1], full)
                q[j] = np.concatenate([d.qpos, d.qvel])
            out["rollout"][str(nt)] = {"seconds": sec,
                                       "final_state_max_abs_diff": float(np.max(np.abs(q - final)))}
    return out


def physics_baseline(batch_size: int, duration_s: float, assets: str | None,
                     threads: list[int], repeats: int = 1, policy_batch: int = 8) -> dict:
    """Collector loop vs the same physics without the policy (module docstring), ``repeats``
    times interleaved; medians of the per-repeat figures."""
    from threadpoolctl import threadpool_limits

    load_before = os.getloadavg()
    reps = []
    for _ in range(repeats):
        with threadpool_limits(1):  # as the collector runs a batch (iter_results)
            run = _collector_run(batch_size, duration_s, assets, policy_batch)
        rep = _replays(run, threads)
        loop_s, parts, robot_s = run["loop_s"], run["parts"], run["robot_s"]
        reps.append({
            "collector_loop_s": loop_s,
            "policy_s": parts["policy"], "readout_s": parts["readout"],
            "observation_s": parts["observation"],
            "rest_python_s": loop_s - rep["batch_step_s"] - sum(parts.values()),
            "physics_mj_step_loop_s": rep["mj_step_loop_s"],
            "physics_batch_s": rep["batch_step_s"],
            "fraction_of_physics_only_mj_step": rep["mj_step_loop_s"] / loop_s,
            "fraction_of_physics_only_batch": rep["batch_step_s"] / loop_s,
            "collector_loop_cpu_s": run["loop_cpu_s"],
            "physics_mj_step_loop_cpu_s": rep["mj_step_loop_cpu_s"],
            "cpu_fraction_of_physics_only_mj_step": rep["mj_step_loop_cpu_s"]
            / run["loop_cpu_s"],
            "fraction_of_rollout_1_thread": (rep["rollout"]["1"]["seconds"] / loop_s
                                             if "1" in rep["rollout"] else None),
            "policy_share_of_collector": parts["policy"] / loop_s,
            "replay_max_abs_state_diff": max(rep["mj_step_loop_max_abs_state_diff"],
                                             rep["batch_max_abs_state_diff"]),
            "rollout": rep["rollout"],
            "simulated_robot_s": robot_s,
            "all_active": bool(run["act"].all()),
        })

    def med(key: str) -> float | None:
        vals = [r[key] for r in reps if r[key] is not None]
        return float(np.median(vals)) if vals else None

    keys = [k for k in reps[0] if isinstance(reps[0][k], float)]
    out: dict = {"batch_size": batch_size, "policy_batch": policy_batch, "repeats": repeats,
                 "ticks": round(reps[0]["simulated_robot_s"] / batch_size / 0.02),
                 "median": {k: med(k) for k in keys}, "runs": reps,
                 "load_average_before": load_before}
    loop_s = out["median"]["collector_loop_s"]
    out["collector_rtf"] = reps[0]["simulated_robot_s"] / loop_s
    out["physics_mj_step_loop_rtf"] = reps[0]["simulated_robot_s"] / out["median"][
        "physics_mj_step_loop_s"]
    return out


def run_case(workers: int, batch_size: int, duration_s: float, assets: str | None,
             sim_batches: int = 1) -> dict:
    cfg = CollectConfig(
        trajectories=workers * batch_size * sim_batches,  # one simulator per worker
        duration_s=duration_s,
        strategy="all",
        seed=123,
        batch_size=batch_size,
        sim_batches=sim_batches,
    )
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        s = collect(cfg, d, assets, workers, progress=False)
        wall = time.perf_counter() - t0
    return {
        "workers": workers,
        "batch_size": batch_size,
        "sim_batches": sim_batches,
        "trajectories": cfg.trajectories,
        "duration_s": duration_s,
        "simulated_robot_s": s["simulated_robot_s"],
        "falls": s["falls"],
        "wall_s": wall,
        "real_time_factor": s["simulated_robot_s"] / wall,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", help="JSON file to write the results to")
    p.add_argument("--duration", type=float, default=20.0, help="seconds per trajectory")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[4, 8, 16])
    p.add_argument("--assets", default=None, help="assets dir (default: $KOOPNAV_G1_ASSETS)")
    p.add_argument("--baseline-batch", type=int, nargs="+", default=[8],
                   help="batch sizes of the physics baseline (the first is 'physics_baseline')")
    p.add_argument("--repeats", type=int, default=3, help="physics-baseline repeats (median)")
    p.add_argument("--sim-batches", type=int, default=1,
                   help="batches per simulator in the collection cases")
    p.add_argument("--policy-batch", type=int, default=8,
                   help="rows per policy product in the baseline (the collector's batch_size)")
    p.add_argument("--baseline-only", action="store_true", help="skip the collection cases")
    args = p.parse_args(argv)
    by_batch = {}
    for bb in args.baseline_batch:
        b = physics_baseline(bb, args.duration, args.assets, sorted(set([1, *args.workers])),
                             args.repeats, args.policy_batch)
        b["load_average_after"] = os.getloadavg()
        med = b["median"]
        print(f"baseline batch {bb}: collector / physics-only throughput, mj_step loop "
              f"{med['fraction_of_physics_only_mj_step']:.3f} wall, "
              f"{med['cpu_fraction_of_physics_only_mj_step']:.3f} CPU; batch call "
              f"{med['fraction_of_physics_only_batch']:.3f} wall (median of {args.repeats}, "
              f"load {b['load_average_before'][0]:.1f}-{b['load_average_after'][0]:.1f})",
              flush=True)
        by_batch[str(bb)] = b
    base = by_batch[str(args.baseline_batch[0])]
    if args.baseline_only:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"physics_baseline": base,
                                              "physics_baseline_by_batch": by_batch},
                                             indent=2) + "\n")
        return 0

    settle = CollectConfig(trajectories=1, duration_s=1.0).settle_s
    paper_robot_s = PAPER_TRAJECTORIES * (PAPER_DURATION_S + settle)
    cases = []
    for w in args.workers:
        for b in args.batch_sizes:
            c = run_case(w, b, args.duration, args.assets, args.sim_batches)
            c["paper_dataset_wall_s"] = paper_robot_s / c["real_time_factor"]
            cases.append(c)
            print(
                f"workers={w} batch={b:3d}: RTF {c['real_time_factor']:6.1f}  "
                f"({c['simulated_robot_s']:.0f} robot-s in {c['wall_s']:.1f} s) -> paper dataset "
                f"{c['paper_dataset_wall_s']:.0f} s",
                flush=True,
            )
    best = max(cases, key=lambda c: c["real_time_factor"])
    result = {
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
        },
        "paper_dataset": {
            "trajectories": PAPER_TRAJECTORIES,
            "duration_s": PAPER_DURATION_S,
            "settle_s": settle,
            "robot_s": paper_robot_s,
        },
        "cases": cases,
        "best": {
            "workers": best["workers"],
            "batch_size": best["batch_size"],
            "real_time_factor": best["real_time_factor"],
            "paper_dataset_wall_s": best["paper_dataset_wall_s"],
        },
        "physics_baseline": base,
        "physics_baseline_by_batch": by_batch,
        "target_wall_s": TARGET_WALL_S,
        "meets_target": best["paper_dataset_wall_s"] <= TARGET_WALL_S,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result["best"]), "meets target:", result["meets_target"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
