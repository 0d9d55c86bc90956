"""``koopnav-sim``: the simulation/data-collection command line (issue 3).

Subcommands:
    assets check [--assets DIR]
    assets fetch [--dest DIR] [--base-url [SOURCE=]URL ...] [--force]
    collect --out DIR --trajectories N --duration S --strategy uniform|linear|normal|all
            --seed K --workers W [--assets DIR] [command-range options]
    fit --server URL --logs DIR --spec JSON|@FILE [--timeout S]
    bench-predict --server URL --out DIR [--logs DIR | --trajectories N --duration S --seed K
            --workers W] [--mlp-samples N] [--mlp-epochs E] [--job ID]
    navigate --server URL --model ID --scenario NAME|FILE --seed K --out DIR
            [--footprint paper|g1_measured] [--margin M] [--solver daqp|osqp] [--replan-hz 10]
    bench-nav --server URL --out DIR [--models K,...] [--model-id KEY=ID ...] [--maps ...]
            [--pairs-corridor 20] [--pairs-maze 5] [--footprints paper,g1_measured]
            [--margin M ...] [--logs DIR | --trajectories N --duration S] [--jobs N] [--fresh]
    track --server URL --model ID --shape square|circle [--size M] [--laps 3] [--solver S]
    bench-track --server URL --out DIR [--models KEY[@SOLVER],...] [--shapes square,circle]
            [--laps 3] [--logs DIR | --trajectories N --duration S] (paper Fig. 6)
    relay --server URL --model ID --scenario FILE --backend unitree|homie --pose odom|mocap
            [--dry-run] [--deadline 0.3] [--vx LO,HI ...] (docs/relay.md)
    demo [--out DIR] [--server URL] [--trajectories 20 --duration 60]
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence

from sim_client.errors import SimClientError


def parse_range(text: str) -> tuple[float, float]:
    """``LO,HI`` or a single ``A`` meaning ``-A,A``."""
    parts = [float(p) for p in text.split(",")]
    if len(parts) == 1:
        return (-abs(parts[0]), abs(parts[0]))
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected LO,HI or A, got {text!r}")
    return (parts[0], parts[1])


def _base_urls(values: list[str] | None) -> dict[str, str]:
    """``--base-url URL`` sets the unitree_rl_gym source; ``--base-url NAME=URL`` any source."""
    out: dict[str, str] = {}
    for v in values or []:
        name, sep, url = v.partition("=")
        if sep and "://" not in name:
            out[name] = url
        else:
            out["unitree_rl_gym"] = v
    return out


def build_parser() -> argparse.ArgumentParser:
    from sim_client.commands import CommandConfig

    d = CommandConfig()
    p = argparse.ArgumentParser(prog="koopnav-sim", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)

    a = sub.add_parser("assets", help="check or fetch the G1 simulation assets")
    asub = a.add_subparsers(dest="assets_cmd", required=True)
    ac = asub.add_parser("check", help="verify every asset file by sha256")
    ac.add_argument("--assets", help="assets dir (default: $KOOPNAV_G1_ASSETS, then cache)")
    af = asub.add_parser("fetch", help="download the assets (pinned unitree_rl_gym commit)")
    af.add_argument("--dest", "--assets", dest="dest", help="target dir (default as check)")
    af.add_argument(
        "--base-url",
        action="append",
        metavar="[SOURCE=]URL",
        help="override a download base (sources: unitree_rl_gym, mjlab); repeatable",
    )
    af.add_argument("--force", action="store_true", help="re-download files that verify")

    c = sub.add_parser("collect", help="collect trajectories (paper section V-B)")
    c.add_argument("--out", required=True, help="output directory")
    c.add_argument("--trajectories", type=int, required=True)
    c.add_argument("--duration", type=float, required=True, help="logged seconds per trajectory")
    c.add_argument("--strategy", default="all", choices=["uniform", "linear", "normal", "all"])
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--workers", type=int, default=1)
    c.add_argument("--batch-size", type=int, default=8, help="robots per batched simulator")
    c.add_argument("--assets", help="assets dir (default: $KOOPNAV_G1_ASSETS, then cache)")
    c.add_argument("--vx", type=parse_range, default=d.vx, help=f"LO,HI or A (default {d.vx})")
    c.add_argument("--vy", type=parse_range, default=d.vy, help=f"LO,HI or A (default {d.vy})")
    c.add_argument("--wz", type=parse_range, default=d.wz, help=f"LO,HI or A (default {d.wz})")
    c.add_argument("--interval", type=float, default=d.interval_s, help="command hold, s")
    c.add_argument("--no-progress", action="store_true")

    f = sub.add_parser("fit", help="upload logs to the service, fit a model, print its id")
    f.add_argument("--server", required=True, help="service base URL, e.g. http://127.0.0.1:8000")
    f.add_argument("--logs", required=True, help="directory of .csv/.npz logs")
    f.add_argument("--spec", default="{}", help="fit body as inline JSON or @FILE (FitBody "
                   "without logs, e.g. '{\"model\": {\"kind\": \"se2_koopman\"}}')")
    f.add_argument("--timeout", type=float, default=3600.0, help="max seconds to wait")
    f.add_argument("--no-progress", action="store_true")

    b = sub.add_parser("bench-predict", help="prediction benchmark (Table I, Fig. 4, Fig. 5)")
    b.add_argument("--server", required=True, help="service base URL")
    b.add_argument("--out", required=True, help="report directory")
    b.add_argument("--logs", help="reuse these logs instead of collecting")
    b.add_argument("--trajectories", type=int, default=150, help="when collecting")
    b.add_argument("--duration", type=float, default=150.0, help="when collecting, s")
    b.add_argument("--seed", type=int, default=0, help="collection seed")
    b.add_argument("--workers", type=int, default=2)
    b.add_argument("--mlp-samples", type=int, default=50_000,
                   help="MLP training-sample cap (sweep base spec max_train_samples)")
    b.add_argument("--mlp-epochs", type=int, default=None, help="MLP epochs (default 400)")
    b.add_argument("--window-stride", type=int, default=1)
    b.add_argument("--job", help="reuse this finished (or running) sweep job: no upload/sweep")
    b.add_argument("--timeout", type=float, default=7200.0, help="max seconds for the sweep")
    b.add_argument("--assets", help="assets dir (default: $KOOPNAV_G1_ASSETS, then cache)")
    b.add_argument("--no-progress", action="store_true")

    n = sub.add_parser("navigate", help="one closed-loop navigation episode (section VI-D)")
    n.add_argument("--server", required=True, help="service base URL")
    n.add_argument("--model", required=True, help="model id (GET /v1/models)")
    n.add_argument("--scenario", required=True, help="built-in name or scenario JSON file")
    n.add_argument("--seed", type=int, default=0, help="draws the start/goal and joint noise")
    n.add_argument("--out", help="directory for summary.json, trajectory.csv, replans.csv")
    n.add_argument("--footprint", default="paper",
                   help="paper (the scenario's) or a built-in name, e.g. g1_measured")
    n.add_argument("--margin", type=float, default=0.0, help="MPC safety margin, m")
    n.add_argument("--solver", default="daqp", help="MPC QP backend (daqp, osqp, ...)")
    n.add_argument("--replan-hz", type=float, default=10.0)
    n.add_argument("--deadline", type=float, default=0.25, help="per-request deadline, s")
    n.add_argument("--assets", help="assets dir (default: $KOOPNAV_G1_ASSETS, then cache)")
    n.add_argument("--latency", action="store_true",
                   help="latency-faithful: the robot walks on the old command while the "
                   "service computes (default: the physics waits)")
    _add_nav_bench_parsers(sub)
    _add_tracking_parsers(sub)
    from sim_client.relay.cli import add_parser as _add_relay_parser

    _add_relay_parser(sub)
    return p


def _add_nav_bench_parsers(sub: argparse._SubParsersAction) -> None:
    """``bench-nav`` (Table II, section VI-D) and ``demo``."""
    from sim_client.bench_nav import DEFAULT_MODELS, HARD_MAPS, MODELS, PAPER_MAPS

    b = sub.add_parser("bench-nav", help="navigation benchmark (Table II, section VI-D)")
    b.add_argument("--server", required=True, help="service base URL")
    b.add_argument("--out", required=True, help="report directory")
    b.add_argument("--models", type=_csv, default=list(DEFAULT_MODELS),
                   help=f"comma-separated, of {','.join(MODELS)} (default "
                   f"{','.join(DEFAULT_MODELS)})")
    b.add_argument("--model-id", action="append", metavar="KEY=ID", default=[],
                   help="use this model id for KEY instead of fitting it; repeatable")
    b.add_argument("--maps", type=_csv, default=[*PAPER_MAPS, *HARD_MAPS],
                   help="comma-separated scenario names (default: the paper's, then the harder)")
    b.add_argument("--pairs-corridor", type=int, default=20, help="start/goal pairs per corridor")
    b.add_argument("--pairs-maze", type=int, default=5, help="start/goal pairs per maze")
    b.add_argument("--seed", type=int, default=0, help="first pair seed")
    b.add_argument("--footprints", type=_csv, default=["paper", "g1_measured"])
    b.add_argument("--margin", type=float, nargs="+", default=[0.0],
                   help="MPC safety margin(s), m; several values give one table each")
    b.add_argument("--solver", default="daqp")
    b.add_argument("--replan-hz", type=float, default=10.0)
    b.add_argument("--logs", help="fit from these logs instead of collecting")
    b.add_argument("--trajectories", type=int, default=30, help="when collecting")
    b.add_argument("--duration", type=float, default=60.0, help="when collecting, s")
    b.add_argument("--collect-seed", type=int, default=0)
    b.add_argument("--workers", type=int, default=2)
    b.add_argument("--assets", help="assets dir (default: $KOOPNAV_G1_ASSETS, then cache)")
    b.add_argument("--jobs", type=int, default=1,
                   help="episodes at once (processes; default 1)")
    b.add_argument("--fresh", action="store_true",
                   help="re-run episodes already in --out (default: reuse them, i.e. resume)")
    b.add_argument("--no-progress", action="store_true")

    d = sub.add_parser("demo", help="end-to-end demo: service, data, fits, corridor and maze")
    d.add_argument("--out", default="koopnav_demo", help="report directory")
    d.add_argument("--server", help="service base URL (default: start one on 127.0.0.1)")
    d.add_argument("--trajectories", type=int, default=20)
    d.add_argument("--duration", type=float, default=60.0, help="s per trajectory")
    d.add_argument("--seed", type=int, default=0, help="collection seed")
    d.add_argument("--episode-seed", type=int, default=0, help="start/goal draw")
    d.add_argument("--workers", type=int, default=2)
    d.add_argument("--maps", type=_csv, default=["corridor_70", "maze_90"])
    d.add_argument("--models", type=_csv, default=["koopman_pa", "se2_koopman"])
    d.add_argument("--assets", help="assets dir (default: $KOOPNAV_G1_ASSETS, then cache)")
    d.add_argument("--no-progress", action="store_true")


def _add_tracking_parsers(sub: argparse._SubParsersAction) -> None:
    """``track`` (one episode) and ``bench-track`` (paper Fig. 6)."""
    from sim_client.tracking import DEFAULT_RUNS, SHAPES

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--server", required=True, help="service base URL")
        p.add_argument("--laps", type=int, default=3)
        p.add_argument("--speed", type=float, default=0.4, help="nominal speed, m/s")
        p.add_argument("--horizon", type=int, default=8, help="MPC steps of 0.5 s")
        p.add_argument("--replan-hz", type=float, default=5.0)
        p.add_argument("--deadline", type=float, default=0.25,
                       help="per-request deadline, s (QP solvers)")
        p.add_argument("--seed", type=int, default=0, help="initial joint noise")
        p.add_argument("--assets", help="assets dir (default: $KOOPNAV_G1_ASSETS, then cache)")
        p.add_argument("--latency", action="store_true",
                       help="latency-faithful: the robot walks on the old command while the "
                       "service computes (default: the physics waits)")

    t = sub.add_parser("track", help="follow a square or circle loop (one episode)")
    common(t)
    t.add_argument("--model", required=True, help="model id")
    t.add_argument("--shape", choices=SHAPES, default="square")
    t.add_argument("--size", type=float, help="square side / circle radius, m")
    t.add_argument("--solver", default="daqp", help="daqp, osqp, ... or ipopt")
    t.add_argument("--out", help="write summary.json, trajectory.csv, replans.csv here")

    b = sub.add_parser("bench-track", help="path tracking benchmark (Fig. 6, section VI-C)")
    common(b)
    b.add_argument("--out", required=True, help="report directory")
    b.add_argument("--models", type=_csv, default=list(DEFAULT_RUNS),
                   help="comma-separated KEY[@SOLVER] (default: " + ",".join(DEFAULT_RUNS)
                   + "; the MLP needs ipopt)")
    b.add_argument("--model-id", action="append", metavar="KEY=ID", default=[],
                   help="use this model id for KEY instead of fitting it; repeatable")
    b.add_argument("--shapes", type=_csv, default=list(SHAPES))
    b.add_argument("--solver", default="daqp", help="QP solver for KEY without @SOLVER")
    b.add_argument("--nlp-deadline", type=float, default=30.0,
                   help="per-request deadline for ipopt runs, s (in simulation the physics "
                   "waits)")
    b.add_argument("--logs", help="fit from these logs instead of collecting")
    b.add_argument("--trajectories", type=int, default=30, help="when collecting")
    b.add_argument("--duration", type=float, default=60.0, help="when collecting, s")
    b.add_argument("--workers", type=int, default=2)
    b.add_argument("--fresh", action="store_true", help="re-run episodes already in --out")
    b.add_argument("--no-progress", action="store_true")


def _track(args: argparse.Namespace) -> int:
    """One tracking episode: the summary JSON on stdout; exit 0 when every lap was driven."""
    from pathlib import Path

    from sim_client.tracking import TrackRun, track

    s = track(TrackRun(
        server=args.server, model_id=args.model, shape=args.shape, size=args.size,
        laps=args.laps, speed=args.speed, horizon=args.horizon, solver=args.solver,
        replan_hz=args.replan_hz, deadline_s=args.deadline, seed=args.seed,
        out=Path(args.out) if args.out else None, assets=args.assets, latency=args.latency))
    print(json.dumps(s))
    return 0 if s["success"] else 1


def _bench_track(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """Fig. 6: tracking.md/json and the PNGs in --out; per run the mean distance on stdout."""
    from pathlib import Path

    from sim_client.tracking import BenchTrackConfig, parse_runs, run_bench_track

    cfg = BenchTrackConfig(
        server=args.server, out=Path(args.out),
        runs=tuple(parse_runs(args.models, args.solver)),
        model_ids=_model_ids(args.model_id), shapes=tuple(args.shapes), laps=args.laps,
        speed=args.speed, horizon=args.horizon, replan_hz=args.replan_hz,
        deadline_s=args.deadline, nlp_deadline_s=args.nlp_deadline, seed=args.seed,
        logs=Path(args.logs) if args.logs else None, trajectories=args.trajectories,
        duration_s=args.duration, workers=args.workers, assets=args.assets,
        progress=not args.no_progress, fresh=args.fresh, latency=args.latency,
        command=" ".join(["koopnav-sim", *map(shlex.quote, argv)]))
    report = run_bench_track(cfg)
    print(f"report in {cfg.out / 'tracking.md'}", file=sys.stderr)
    print(json.dumps({f"{e['shape']} {e['label']}": {
        k: e[k] for k in ("outcome", "laps", "mean_distance")} | {
        "solve_ms_mean": e["solve_ms"]["mean"]} for e in report["episodes"]}))
    return 0


def _model_ids(items: list[str]) -> dict[str, str]:
    """``KEY=ID`` flags -> dict; :class:`ConfigError` on a malformed one."""
    from sim_client.errors import ConfigError

    given = {}
    for kv in items:
        key, sep, mid = kv.partition("=")
        if not sep or not mid:
            raise ConfigError(f"--model-id: expected KEY=ID, got {kv!r}")
        given[key] = mid
    return given


def _demo(args: argparse.Namespace) -> int:
    """``koopnav-sim demo``: the report path on stderr, the episode outcomes on stdout."""
    from pathlib import Path

    from sim_client.demo import DemoConfig, run_demo

    r = run_demo(DemoConfig(
        out=Path(args.out), server=args.server, trajectories=args.trajectories,
        duration_s=args.duration, seed=args.seed, workers=args.workers, maps=tuple(args.maps),
        models=tuple(args.models), episode_seed=args.episode_seed, assets=args.assets,
        progress=not args.no_progress,
    ))
    print(json.dumps({f"{e['scenario']} {e['model_key']}": e["outcome"] for e in r["episodes"]}))
    return 0


def _csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _bench_nav(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """Table II: the markdown/JSON/PNGs in --out, the total row per model on stdout."""
    from pathlib import Path

    from sim_client.bench_nav import BenchNavConfig, run_bench_nav
    from sim_client.errors import ConfigError

    given = _model_ids(args.model_id)
    if args.pairs_corridor < 0 or args.pairs_maze < 0:
        raise ConfigError("--pairs-corridor / --pairs-maze must be >= 0")
    if args.jobs < 1:
        raise ConfigError("--jobs must be >= 1")
    cfg = BenchNavConfig(
        server=args.server, out=Path(args.out), models=tuple(args.models), model_ids=given,
        maps=tuple(args.maps), pairs_corridor=args.pairs_corridor, pairs_maze=args.pairs_maze,
        seed0=args.seed, footprints=tuple(args.footprints), margins=tuple(args.margin),
        solver=args.solver, replan_hz=args.replan_hz,
        logs=Path(args.logs) if args.logs else None, trajectories=args.trajectories,
        duration_s=args.duration, collect_seed=args.collect_seed, workers=args.workers,
        assets=args.assets, progress=not args.no_progress, jobs=args.jobs, fresh=args.fresh,
        command=" ".join(["koopnav-sim", *map(shlex.quote, argv)]),
    )
    report = run_bench_nav(cfg)
    print(f"report in {cfg.out / 'table2.md'}", file=sys.stderr)
    print(json.dumps({f"{t['footprint']} m{t['margin']:g}": {
        r["model"]: {k: r["total"].get(k) for k in ("n", "success", "collision_free",
                                                    "mean_violation", "max_violation")}
        for r in t["rows"]} for t in report["tables"]}))
    return 0


def _spec(text: str) -> dict:
    """``--spec``: inline JSON or ``@FILE``; must be a JSON object."""
    from pathlib import Path

    from sim_client.errors import ConfigError

    if text.startswith("@"):
        try:
            text = Path(text[1:]).read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"--spec: cannot read {text[1:]}: {exc}") from exc
    try:
        spec = json.loads(text)
    except ValueError as exc:
        raise ConfigError(f"--spec is not valid JSON: {exc}") from exc
    if not isinstance(spec, dict):
        raise ConfigError("--spec must be a JSON object")
    return spec


def _fit(args: argparse.Namespace) -> int:
    """Upload every log in --logs, start one fit, wait, print the model id."""
    from sim_client.client import ServiceClient, find_logs

    spec = _spec(args.spec)
    files = find_logs(args.logs)
    with ServiceClient(args.server) as client:
        ids = client.upload_logs(files, progress=not args.no_progress)
        body = {**spec, "logs": [*spec.get("logs", []), *ids]}
        job_id = client.start_fit(body)
        job = client.wait(job_id, timeout=args.timeout, progress=not args.no_progress)
        model_id = job["model_id"]
        m = client.model(model_id).get("metrics") or {}
    roll = m.get("rollout_rmse_pos") or [None]
    summary = {k: m.get(k) for k in ("rmse_phys", "rmse_pos", "rmse_vel")}
    print(f"{model_id}: " + " ".join(f"{k}={v:.4f}" for k, v in summary.items() if v is not None)
          + (f" rollout_rmse_pos[{len(roll)}]={roll[-1]:.4f}" if roll[-1] is not None else "")
          + f" ({len(ids)} logs, job {job_id})", file=sys.stderr)
    print(model_id)
    return 0


def _bench(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from pathlib import Path

    from sim_client.bench import BenchConfig, run_bench

    cfg = BenchConfig(
        server=args.server, out=Path(args.out), logs=Path(args.logs) if args.logs else None,
        trajectories=args.trajectories, duration_s=args.duration, seed=args.seed,
        workers=args.workers, mlp_samples=args.mlp_samples, mlp_epochs=args.mlp_epochs,
        window_stride=args.window_stride, job=args.job, timeout_s=args.timeout,
        assets=args.assets, progress=not args.no_progress,
        command=" ".join(["koopnav-sim", *map(shlex.quote, argv)]),
    )
    report = run_bench(cfg)
    bar = report["bar"]
    print(f"report in {cfg.out / 'report.md'}; structured model bar: "
          f"{'PASS' if bar['pass'] else 'FAIL'}", file=sys.stderr)
    print(json.dumps({c["check"]: round(c["value"], 4) for c in bar["checks"]}
                     | {"pass": bar["pass"]}))
    return 0


def _navigate(args: argparse.Namespace) -> int:
    """One episode; the summary JSON on stdout, incidents on stderr; exit 0 on success, else 1."""
    from pathlib import Path

    from sim_client.navigate import NavRun, navigate

    s = navigate(NavRun(
        server=args.server, model_id=args.model, scenario=args.scenario, seed=args.seed,
        out=Path(args.out) if args.out else None, footprint=args.footprint, margin=args.margin,
        solver=args.solver, replan_hz=args.replan_hz, deadline_s=args.deadline,
        assets=args.assets, latency=args.latency,
    ))
    for inc in s.pop("incident_log"):
        print(f"koopnav-sim: t={inc['t']:.2f} s {inc['kind']}: {inc['message']} -> "
              f"{inc['action']}", file=sys.stderr)
    s.pop("config", None)
    print(json.dumps(s))
    return 0 if s["success"] else 1


def _run(args: argparse.Namespace) -> int:
    from sim_client import assets

    if args.cmd == "assets":
        if args.assets_cmd == "check":
            d = assets.check(args.assets)
            print(f"ok: {len(assets.entries())} files verified in {d}")
            return 0
        d = assets.fetch(
            args.dest,
            _base_urls(args.base_url),
            force=args.force,
            progress=lambda name: print(f"fetching {name}", file=sys.stderr),
        )
        print(f"ok: assets in {d}")
        return 0

    if args.cmd == "fit":
        return _fit(args)
    if args.cmd == "bench-predict":
        return _bench(args, args.argv)
    if args.cmd == "navigate":
        return _navigate(args)
    if args.cmd == "relay":
        from sim_client.relay.cli import run as _relay

        return _relay(args)
    if args.cmd == "bench-nav":
        return _bench_nav(args, args.argv)
    if args.cmd == "demo":
        return _demo(args)
    if args.cmd == "track":
        return _track(args)
    if args.cmd == "bench-track":
        return _bench_track(args, args.argv)

    from sim_client.collect import CollectConfig, collect
    from sim_client.commands import CommandConfig

    cfg = CollectConfig(
        trajectories=args.trajectories,
        duration_s=args.duration,
        strategy=args.strategy,
        seed=args.seed,
        commands=CommandConfig(vx=args.vx, vy=args.vy, wz=args.wz, interval_s=args.interval),
        batch_size=args.batch_size,
    )
    summary = collect(cfg, args.out, args.assets, args.workers, progress=not args.no_progress)
    keys = ("trajectories", "logs_written", "falls", "fall_rate", "wall_s", "real_time_factor")
    print(json.dumps({k: summary[k] for k in keys}))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point ``koopnav-sim``; errors become one message and exit status 2."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        return _run(args)
    except SimClientError as exc:
        print(f"koopnav-sim: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
