"""``koopnav-sim``: the command line of the simulation client, one module per subcommand.

Each module holds an ``add_parser(subparsers)`` / ``run(args) -> int`` pair (the parser and
what it runs); :mod:`.args` holds the value parsers and options they share. Subcommands:
``assets check|fetch``, ``collect``, ``fit``, ``bench-predict``, ``navigate``, ``bench-nav``,
``gen-scenarios``, ``demo``, ``track``, ``bench-track``, ``relay`` (``koopnav-sim SUBCOMMAND
--help`` lists each one's options and defaults; docs/sim_client.md, docs/navigation.md and
docs/relay.md describe them). Errors that ``sim_client`` raises on purpose become one line and
exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from sim_client.cli import (
    assets,
    bench_nav,
    bench_predict,
    bench_track,
    collect,
    demo,
    fit,
    gen_scenarios,
    navigate,
    relay,
    track,
)
from sim_client.errors import SimClientError
from sim_client.g1.assets import absolute_env

#: the subcommands in ``--help`` order
COMMANDS = (assets, collect, fit, bench_predict, navigate, bench_nav, gen_scenarios, demo, track,
            bench_track, relay)


def build_parser() -> argparse.ArgumentParser:
    """The ``koopnav-sim`` parser: one subparser per module of :data:`COMMANDS`."""
    p = argparse.ArgumentParser(
        prog="koopnav-sim",
        description="koopnav's G1 simulation client: assets, data collection, fits, the "
        "paper's benchmarks, closed-loop navigation and the physical-robot relay.")
    sub = p.add_subparsers(dest="cmd", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point ``koopnav-sim``; errors become one message and exit status 2."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    absolute_env()
    args.argv = argv
    try:
        code: int = args.run(args)
        return code
    except SimClientError as exc:
        print(f"koopnav-sim: error: {exc}", file=sys.stderr)
        return 2
