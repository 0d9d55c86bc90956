"""Real-time factor of G1 data collection, and the paper-size dataset's wall time.

RTF = simulated robot-seconds per wall second of a whole ``sim_client.data.collect.collect`` run
(worker start-up, policy loading and CSV writing included). Each case runs ``workers x
batch_size`` trajectories so every worker gets exactly one batch. The extrapolation to the
paper's dataset (section V-B: 150 trajectories x 150 s at 50 Hz, plus our 1 s settle each) is
``robot_seconds / RTF`` of the best case.

Physics-only baseline (issue 16; same model, same process, same core, same run): one batch is
simulated by the collector's own loop (``_simulate``: read-out, observation, batched policy,
10 engine-PD physics steps per tick), recording every robot's actuator targets and active mask;
then the same physics is replayed from the same initial states without the policy, (a) as a
Python loop of ``mj_step(nstep=10)`` per robot and tick, and (b) through MuJoCo's ``rollout``
module (C threads, one thread per worker, open-loop controls). The replay reaches the same final
states (checked), so the fraction ``physics-only time / collector time`` is the share of the
collector's time that is physics; the rest is split into the policy, and read-out + observation
+ Python (timed inside the same run).

Usage::

    KOOPNAV_G1_ASSETS=../shared/g1 python benchmarks/bench_collect.py out.json \
        [--duration 20] [--workers 1 2] [--batch-sizes 4 8 16] [--baseline-batch 8]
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


def physics_baseline(batch_size: int, duration_s: float, assets: str | None,
                     threads: list[int]) -> dict:
    """Collector loop vs the same physics without the policy (module docstring)."""
    import mujoco

    from sim_client.g1 import constants as C
    from sim_client.g1.assets import resolve_dir
    from sim_client.g1.policy import BatchedPolicy
    from sim_client.g1.sim import G1BatchSim

    cfg = CollectConfig(trajectories=batch_size, duration_s=duration_s, strategy="all",
                        seed=123, batch_size=batch_size)
    weights = collect_mod._policy_weights(resolve_dir(assets))
    n = batch_size
    sim = G1BatchSim(n, assets, policy=BatchedPolicy.from_state_dict(weights, n),
                     init_noise=cfg.init_noise)
    plans = [collect_mod.plan(cfg, i) for i in range(n)]
    for j, (_, _, reset_ss) in enumerate(plans):
        sim.reset(j, reset_ss)
    m = sim.model
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(m, spec)
    init = np.empty((n, nstate))
    for j, d in enumerate(sim.datas):
        mujoco.mj_getState(m, d, init[j], spec)
    ctrls: list[np.ndarray] = []
    actives: list[np.ndarray] = []
    policy_s = 0.0
    policy = sim.policy

    def timed_policy(obs: np.ndarray) -> np.ndarray:
        nonlocal policy_s
        t = time.perf_counter()
        out = policy(obs)
        policy_s += time.perf_counter() - t
        return out

    sim.policy = timed_policy  # type: ignore[assignment]
    step = sim.step
    step_s = 0.0

    def recording_step(command: np.ndarray) -> None:
        nonlocal step_s
        actives.append(sim.active.copy())
        t = time.perf_counter()
        step(command)
        step_s += time.perf_counter() - t
        ctrls.append(np.stack([d.ctrl for d in sim.datas]))

    sim.step = recording_step  # type: ignore[method-assign]
    parts = {"readout": 0.0, "observation": 0.0}

    def timed(name: str, fn):
        def call(*a):
            t = time.perf_counter()
            out = fn(*a)
            parts[name] += time.perf_counter() - t
            return out

        return call

    sim.readout = timed("readout", sim.readout)  # type: ignore[method-assign]
    sim.observation = timed("observation", sim.observation)  # type: ignore[method-assign]
    settle, rows_n = collect_mod._ticks(cfg.settle_s), collect_mod._ticks(cfg.duration_s) + 1
    sched = np.stack([p[1].commands for p in plans])
    t0 = time.perf_counter()
    collect_mod._simulate(sim, sched, settle, rows_n)
    loop_s = time.perf_counter() - t0
    final = np.stack([np.concatenate([d.qpos, d.qvel]) for d in sim.datas])
    U, act = np.stack(ctrls, axis=1), np.stack(actives, axis=1)  # (n, ticks, nu), (n, ticks)
    ticks = U.shape[1]
    robot_s = float(act.sum()) * C.POLICY_DT

    # (a) the same physics, Python loop of mj_step(nstep=10), no policy
    datas = [mujoco.MjData(m) for _ in range(n)]
    for j, d in enumerate(datas):
        mujoco.mj_setState(m, d, init[j], spec)
    t0 = time.perf_counter()
    for k in range(ticks):
        for j, d in enumerate(datas):
            if act[j, k]:
                d.ctrl[:] = U[j, k]
                mujoco.mj_step(m, d, nstep=C.DECIMATION)
    loop_phys_s = time.perf_counter() - t0
    replay = np.stack([np.concatenate([d.qpos, d.qvel]) for d in datas])
    out: dict = {
        "batch_size": n, "ticks": ticks, "simulated_robot_s": robot_s,
        "collector_loop_s": loop_s, "collector_rtf": robot_s / loop_s,
        "policy_s": policy_s, "step_s_incl_policy": step_s,
        "readout_s": parts["readout"], "observation_s": parts["observation"],
        "rest_python_s": loop_s - loop_phys_s - policy_s - parts["readout"]
        - parts["observation"],
        "physics_mj_step_loop_s": loop_phys_s, "physics_mj_step_loop_rtf": robot_s / loop_phys_s,
        "fraction_of_physics_only_mj_step": loop_phys_s / loop_s,
        "policy_share_of_collector": policy_s / loop_s,
        "replay_max_abs_state_diff": float(np.max(np.abs(replay - final))),
        "all_active": bool(act.all()),
        "rollout": {},
    }
    # (b) MuJoCo's rollout module: controls per physics step (each tick's target held 10 steps)
    if act.all():
        from mujoco import rollout

        control = np.repeat(U, C.DECIMATION, axis=1)
        for nt in threads:
            rd = [mujoco.MjData(m) for _ in range(nt)]
            rollout.rollout(m, rd, init, control[:, :10])  # warm-up: thread pool, allocations
            t0 = time.perf_counter()
            state, _ = rollout.rollout(m, rd, init, control)
            sec = time.perf_counter() - t0
            end = state[:, -1]
            q = np.empty((n, m.nq + m.nv))
            for j in range(n):
                d = mujoco.MjData(m)
                mujoco.mj_setState(m, d, end[j], spec)
                q[j] = np.concatenate([d.qpos, d.qvel])
            out["rollout"][str(nt)] = {
                "seconds": sec, "rtf": robot_s / sec,
                "collector_fraction_if_1_thread": sec / loop_s if nt == 1 else None,
                "final_state_max_abs_diff": float(np.max(np.abs(q - final))),
            }
    return out


def run_case(workers: int, batch_size: int, duration_s: float, assets: str | None) -> dict:
    cfg = CollectConfig(
        trajectories=workers * batch_size,
        duration_s=duration_s,
        strategy="all",
        seed=123,
        batch_size=batch_size,
    )
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        s = collect(cfg, d, assets, workers, progress=False)
        wall = time.perf_counter() - t0
    return {
        "workers": workers,
        "batch_size": batch_size,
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
    p.add_argument("--baseline-batch", type=int, default=8, help="batch of the physics baseline")
    args = p.parse_args(argv)
    base = physics_baseline(args.baseline_batch, args.duration, args.assets,
                            sorted(set([1, *args.workers])))
    print(json.dumps(base, indent=2), flush=True)

    settle = CollectConfig(trajectories=1, duration_s=1.0).settle_s
    paper_robot_s = PAPER_TRAJECTORIES * (PAPER_DURATION_S + settle)
    cases = []
    for w in args.workers:
        for b in args.batch_sizes:
            c = run_case(w, b, args.duration, args.assets)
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
        "target_wall_s": TARGET_WALL_S,
        "meets_target": best["paper_dataset_wall_s"] <= TARGET_WALL_S,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result["best"]), "meets target:", result["meets_target"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
