"""``koopnav-sim assets check|fetch``: verify or download the G1 simulation assets."""

from __future__ import annotations

import argparse
import sys

from sim_client.cli.args import ASSETS_HELP, HelpFormatter, add_command
from sim_client.g1 import assets


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    a = add_command(sub, "assets", "check or fetch the G1 simulation assets")
    asub = a.add_subparsers(dest="assets_cmd", required=True, metavar="{check,fetch}",
                            help="check: verify the files; fetch: download them")
    ac = asub.add_parser("check", help="verify every asset file by sha256",
                         formatter_class=HelpFormatter)
    ac.add_argument("--assets", help=ASSETS_HELP)
    af = asub.add_parser("fetch", help="download the assets (pinned unitree_rl_gym commit)",
                         formatter_class=HelpFormatter)
    af.add_argument("--dest", "--assets", dest="dest", help="target " + ASSETS_HELP)
    af.add_argument("--base-url", action="append", metavar="[SOURCE=]URL",
                    help="override a download base (sources: unitree_rl_gym, mjlab); "
                    "repeatable (default: the manifest's)")
    af.add_argument("--force", action="store_true", help="re-download files that verify")
    a.set_defaults(run=run)


def base_urls(values: list[str] | None) -> dict[str, str]:
    """``--base-url URL`` sets the unitree_rl_gym source; ``--base-url NAME=URL`` any source."""
    out: dict[str, str] = {}
    for v in values or []:
        name, sep, url = v.partition("=")
        if sep and "://" not in name:
            out[name] = url
        else:
            out["unitree_rl_gym"] = v
    return out


def run(args: argparse.Namespace) -> int:
    """``check``: ok and the file count, or the problems (exit 2); ``fetch``: where they are."""
    if args.assets_cmd == "check":
        d = assets.check(args.assets)
        print(f"ok: {len(assets.entries())} files verified in {d}")
        return 0
    d = assets.fetch(
        args.dest,
        base_urls(args.base_url),
        force=args.force,
        progress=lambda name: print(f"fetching {name}", file=sys.stderr),
    )
    print(f"ok: assets in {d}")
    return 0
