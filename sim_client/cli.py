"""``koopnav-sim``: the simulation/data-collection command line (issue 3).

Subcommands:
    assets check [--assets DIR]
    assets fetch [--dest DIR] [--base-url [SOURCE=]URL ...] [--force]
    collect --out DIR --trajectories N --duration S --strategy uniform|linear|normal|all
            --seed K --workers W [--assets DIR] [command-range options]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from sim_client.errors import SimClientError


def _range(text: str) -> tuple[float, float]:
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
    c.add_argument("--vx", type=_range, default=d.vx, help=f"LO,HI or A (default {d.vx})")
    c.add_argument("--vy", type=_range, default=d.vy, help=f"LO,HI or A (default {d.vy})")
    c.add_argument("--wz", type=_range, default=d.wz, help=f"LO,HI or A (default {d.wz})")
    c.add_argument("--interval", type=float, default=d.interval_s, help="command hold, s")
    c.add_argument("--no-progress", action="store_true")
    return p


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
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except SimClientError as exc:
        print(f"koopnav-sim: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
