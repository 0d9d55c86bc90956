"""``koopnav-sim gen-scenarios``: write seeded generated maps (sim_client.nav.generate)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sim_client.cli.args import add_command
from sim_client.errors import ConfigError
from sim_client.nav.generate import FAMILIES, RANGES, write_family
from sim_client.nav.scenarios import load, plot


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    g = add_command(sub, "gen-scenarios",
                    "write generated scenario files: seeded map families, each map valid and "
                    "solvable")
    g.add_argument("--family", required=True, choices=FAMILIES,
                   help="map family: " + "; ".join(f"{f} (passages {lo:g}..{hi:g} m)"
                                                   for f, (lo, hi) in RANGES.items()))
    g.add_argument("--count", type=int, default=10, help="maps to write")
    g.add_argument("--seed", type=int, default=0,
                   help="seed of the first map (maps seed .. seed + count - 1)")
    g.add_argument("--out", required=True, help="directory for <family>_<seed>.json")
    g.add_argument("--plot", action="store_true",
                   help="also draw each map to <family>_<seed>.png (needs matplotlib)")
    g.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Write the files; one JSON line per map on stdout (file, narrowest passage, path)."""
    if args.count < 1 or args.seed < 0:
        raise ConfigError("--count must be >= 1 and --seed >= 0")
    paths = write_family(args.family, args.count, Path(args.out), args.seed)
    for p in paths:
        data = json.loads(p.read_text(encoding="utf-8"))
        gen = data["generator"]
        if args.plot:
            plot(load(p), p.with_suffix(".png"))
        print(json.dumps({"file": str(p), "min_width": round(gen["min_width"], 3),
                          "path_length": gen["path_length"],
                          "time_limit_s": data["time_limit_s"]}))
    print(f"{len(paths)} {args.family} maps in {args.out}", file=sys.stderr)
    return 0
