"""Closed-loop navigation outcomes of one version of the code, to compare two (issue 16).

    python benchmarks/compare_navigation.py OUT_DIR [--pairs-corridor 2] [--pairs-maze 1]

``koopnav-sim bench-nav`` with the Integrator model (its fit needs no collected logs) on the
paper's corridor_70, corridor_55 and maze_90 with their footprints, fixed seeds, a local
service started from this checkout, and the G1 assets of ``KOOPNAV_G1_ASSETS``. Prints one JSON
line per episode (outcome, success, time, violation, wall contacts, replans, solve time); run it
on both versions and compare everything but the timings.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

KEYS = ("scenario", "seed", "outcome", "success", "collision_free_success", "time_s",
        "max_violation", "contacts", "replans", "solve_ms_p50", "rtt_ms_p50")


def main() -> int:
    from sim_client.cli import main as cli
    from sim_client.experiments.demo import local_service
    from tests.helpers import integrator_logs

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--pairs-corridor", type=int, default=2)
    ap.add_argument("--pairs-maze", type=int, default=1)
    args = ap.parse_args()
    assets = os.environ.get("KOOPNAV_G1_ASSETS", "")
    with tempfile.TemporaryDirectory() as tmp:
        logs = integrator_logs(Path(tmp) / "logs")
        argv = ["bench-nav", "--out", str(args.out), "--models", "integrator", "--maps",
                "corridor_70,corridor_55,maze_90", "--pairs-corridor", str(args.pairs_corridor),
                "--pairs-maze", str(args.pairs_maze), "--footprints", "paper", "--logs",
                str(logs), "--assets", assets, "--no-progress", "--fresh"]
        with local_service(Path(tmp) / "store") as url:
            rc = cli([*argv, "--server", url])
    report = json.loads((args.out / "table2.json").read_text())
    for ep in report["episodes"]:
        print(json.dumps({k: ep.get(k) for k in KEYS}))
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
