"""``koopnav-sim bench-nav``: the navigation benchmark (Table II, section VI-D)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sim_client.cli.args import (
    add_assets,
    add_command,
    add_controller,
    add_dataset,
    add_model_id,
    add_no_progress,
    add_server,
    command_line,
    csv_list,
    model_ids,
    optional_path,
)
from sim_client.errors import ConfigError
from sim_client.experiments.bench_nav import (
    DEFAULT_MODELS,
    FAMILY_MODELS,
    HARD_MAPS,
    PAPER_MAPS,
    BenchNavConfig,
    run_bench_nav,
)
from sim_client.experiments.common import MODELS
from sim_client.g1 import constants as C
from sim_client.nav.generate import FAMILIES


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    b = add_command(sub, "bench-nav", "navigation benchmark (Table II, section VI-D)")
    add_server(b)
    b.add_argument("--out", required=True, help="report directory")
    b.add_argument("--models", type=csv_list,
                   help=f"comma-separated, of {','.join(MODELS)} (default: "
                   f"{','.join(DEFAULT_MODELS)}; with --family: {','.join(FAMILY_MODELS)}, "
                   "the service's default kind)")
    add_model_id(b)
    b.add_argument("--maps", type=csv_list,
                   help="comma-separated scenario names or files (default: the paper's, "
                   f"{','.join(PAPER_MAPS)}, then the harder ones, {','.join(HARD_MAPS)}; "
                   "with --family: none)")
    b.add_argument("--family", type=csv_list, default=[],
                   help=f"comma-separated generated map families, of {','.join(FAMILIES)}: "
                   "--count maps each, written to OUT/maps/, reported in OUT/family.md")
    b.add_argument("--count", type=int, default=100, help="maps per --family")
    b.add_argument("--family-seed", type=int, default=0, help="seed of the first map of a "
                   "family (maps family-seed .. family-seed + count - 1)")
    b.add_argument("--pairs-generated", type=int, default=1,
                   help="start/goal pairs per generated map")
    b.add_argument("--pairs-corridor", type=int, default=20, help="start/goal pairs per corridor")
    b.add_argument("--pairs-maze", type=int, default=5, help="start/goal pairs per maze")
    b.add_argument("--seed", type=int, default=0, help="first pair seed")
    b.add_argument("--footprints", type=csv_list,
                   help="comma-separated footprints: paper (each map's own) or built-in names "
                   f"(default {C.DEFAULT_FOOTPRINT}; paper,{C.DEFAULT_FOOTPRINT} for Table II "
                   "beside the paper's footprints; a generated map's own is "
                   f"{C.DEFAULT_FOOTPRINT} too)")
    b.add_argument("--substeps", type=int, default=None,
                   help="MPC sub-knots per segment (the sessions API's substeps); default: the "
                   "service's")
    b.add_argument("--margin", type=float, nargs="+", default=[C.DEFAULT_MARGIN],
                   help="MPC safety margin(s), m; several values give one table each "
                   f"(default {C.DEFAULT_MARGIN:g})")
    b.add_argument("--solver", default="daqp", help="MPC QP backend")
    b.add_argument("--replan-hz", type=float, default=10.0, help="replanning rate, robot time")
    add_dataset(b, trajectories=30, duration=60.0)
    b.add_argument("--collect-seed", type=int, default=0, help="collection seed")
    add_controller(b)
    add_assets(b)
    b.add_argument("--jobs", type=int, default=1, help="episodes at once (processes)")
    b.add_argument("--fresh", action="store_true",
                   help="re-run episodes already in --out (default: reuse them, i.e. resume)")
    b.add_argument("--record", action="store_true",
                   help="write each episode's recording (episode.mcap in its folder: a ROS 2 "
                   "bag that Foxglove opens)")
    add_no_progress(b)
    b.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Table II: the markdown/JSON/PNGs in --out, the total row per model on stdout."""
    given = model_ids(args.model_id)
    if args.pairs_corridor < 0 or args.pairs_maze < 0:
        raise ConfigError("--pairs-corridor / --pairs-maze must be >= 0")
    if args.jobs < 1:
        raise ConfigError("--jobs must be >= 1")
    if args.count < 1 or args.pairs_generated < 1 or args.family_seed < 0:
        raise ConfigError("--count and --pairs-generated must be >= 1, --family-seed >= 0")
    fam = bool(args.family)
    models = args.models or list(FAMILY_MODELS if fam else DEFAULT_MODELS)
    maps = args.maps if args.maps is not None else ([] if fam else [*PAPER_MAPS, *HARD_MAPS])
    footprints = args.footprints or [C.DEFAULT_FOOTPRINT]
    cfg = BenchNavConfig(
        server=args.server, out=Path(args.out), models=tuple(models), model_ids=given,
        maps=tuple(maps), pairs_corridor=args.pairs_corridor, pairs_maze=args.pairs_maze,
        seed0=args.seed, footprints=tuple(footprints), margins=tuple(args.margin),
        solver=args.solver, substeps=args.substeps, replan_hz=args.replan_hz,
        weight_yaw=args.weight_yaw, slow_distance=args.slow_distance, on_relaxed=args.on_relaxed,
        max_escapes=args.max_escapes,
        logs=optional_path(args.logs),
        trajectories=args.trajectories, duration_s=args.duration,
        collect_seed=args.collect_seed, workers=args.workers, assets=args.assets,
        progress=not args.no_progress, jobs=args.jobs, fresh=args.fresh, record=args.record,
        command=command_line(args.argv), families=tuple(args.family), count=args.count,
        family_seed=args.family_seed, pairs_generated=args.pairs_generated,
    )
    report = run_bench_nav(cfg)
    print(f"report in {cfg.out / ('family.md' if fam else 'table2.md')}", file=sys.stderr)
    keys = ("n", "success", "collision_free", "stuck", "falls", "mean_violation",
            "max_violation")
    out = {f"{t['footprint']} m{t['margin']:g}": {
        r["model"]: {k: r["total"].get(k) for k in keys}
        for r in t["rows"]} for t in report["tables"]}
    for r in report["families"]:
        out.setdefault(f"{r['family']} {r['footprint']} m{r['margin']:g}", {})[r["model"]] = {
            **{k: r.get(k) for k in keys}, "failures": len(r["failures"])}
    print(json.dumps(out))
    return 0
