"""Replay a navigation episode's states through a fresh session, in process: the cost per step.

A ``koopnav-sim navigate --out RUN`` episode wrote the robot's state at every 50 Hz tick
(``RUN/trajectory.csv``) and its start and goal (``RUN/summary.json``). This opens the session
the client opened (``sim_client.nav.loop.session_body``, A* clearance = half width + ``--extra``)
in an in-process app on ``--store`` and POSTs the states at the replan times (every 0.1 s) up
to ``--until`` s, twice in the same process, interleaved step by step:

* ``per_circle``: the code as it is (one slack per knot and footprint circle in the relaxed QP);
* ``per_obstacle``: the relaxed QP's slacks as before issue 13's maze fix (one per knot,
  circle and obstacle: ``slack_groups`` patched back to that grouping).

It reports the service's own ``solve_ms`` per step (p50, p99, max; and over the steps whose
answer came from the slack-relaxed problem), the largest relaxed QP, and writes JSON to OUT.

Usage: python benchmarks/replay_session.py benchmarks/results/replay_maze_0079.json \\
           --store STORE --model MODEL_ID --scenario MAP.json --run RUN [--until 9]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import csv
import json
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fastapi.testclient import TestClient

from service.arrays import IndexArray
from service.core.config import Settings
from service.main import create_app
from service.mpc.constraints import Near, ObstacleField
from sim_client.nav import scenarios as S
from sim_client.nav.loop import NavConfig, session_body

VARIANTS = ("per_circle", "per_obstacle")


def per_obstacle_groups(self: ObstacleField, near: Near) -> tuple[IndexArray, int]:
    """The grouping before the fix: one slack per (segment end knot, circle, obstacle)."""
    act = self.active(near)
    p, i, j = np.nonzero(act)
    if self.substeps <= 0:
        return np.arange(p.shape[0]), int(p.shape[0])
    step = self.substeps + 1
    key = (((p + step) // step) * act.shape[1] + i) * act.shape[2] + j
    uniq, group = np.unique(key, return_inverse=True)
    return group.astype(np.intp), int(uniq.shape[0])


@contextmanager
def variant(name: str, sizes: list[int]) -> Iterator[None]:
    """Run with ``name``'s slack grouping; record the relaxed QPs' variable counts."""
    new = ObstacleField.slack_groups
    groups: Callable[[ObstacleField, Near], tuple[IndexArray, int]] = (
        new if name == "per_circle" else per_obstacle_groups)

    def recording(self: ObstacleField, near: Near) -> tuple[IndexArray, int]:
        g = groups(self, near)
        sizes.append(g[1])
        return g

    ObstacleField.slack_groups = recording  # type: ignore[method-assign]
    try:
        yield
    finally:
        ObstacleField.slack_groups = new  # type: ignore[method-assign]


def states(run: Path, until: float) -> list[dict[str, float]]:
    out = []
    with (run / "trajectory.csv").open() as f:
        for r in csv.DictReader(f):
            t = float(r["t"])
            if t > until + 1e-9:
                break
            if abs(t * 10 - round(t * 10)) < 1e-6:  # the replan ticks (10 Hz)
                st = {k: float(r[k]) for k in ("px", "py", "yaw", "vx", "vy", "wz", "phase")}
                out.append(st)
    return out


def stats(ms: list[float]) -> dict[str, Any]:
    if not ms:
        return {"n": 0}
    a = np.asarray(ms)
    return {"n": len(ms), "p50": round(float(np.median(a)), 2),
            "p99": round(float(np.percentile(a, 99)), 2), "max": round(float(a.max()), 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--store", type=Path, required=True)
    ap.add_argument("--model", required=True)
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--run", type=Path, required=True, help="a navigate --out directory")
    ap.add_argument("--until", type=float, default=9.0)
    ap.add_argument("--extra", type=float, default=0.1, help="A* clearance beyond half width")
    args = ap.parse_args()
    sc = S.load(args.scenario)
    summary = json.loads((args.run / "summary.json").read_text())
    body = session_body(sc, NavConfig(model_id=args.model), tuple(summary["start"][:2]),
                        tuple(summary["goal"]), args.extra)
    seq = states(args.run, args.until)
    res: dict[str, dict[str, Any]] = {v: {"steps": [], "sizes": []} for v in VARIANTS}
    with TestClient(create_app(Settings(store=args.store))) as c:
        sid = {}
        for v in VARIANTS:
            r = c.post("/v1/sessions", json=body)
            r.raise_for_status()
            sid[v] = r.json()["id"]
        for st in seq:
            for v in VARIANTS:
                with variant(v, res[v]["sizes"]):
                    a = c.post(f"/v1/sessions/{sid[v]}/step", json={"state": st}).json()
                res[v]["steps"].append({"status": a["status"], "solve_ms": a["solve_ms"],
                                        "relaxed": "slack-relaxed" in a["message"],
                                        "violation": a["violation"]})
    report: dict[str, Any] = {"scenario": sc.name, "model": args.model, "steps": len(seq),
                              "until_s": args.until}
    for v in VARIANTS:
        steps = res[v]["steps"]
        report[v] = {
            "all": stats([s["solve_ms"] for s in steps]),
            "relaxed_steps": stats([s["solve_ms"] for s in steps if s["relaxed"]]),
            "largest_relaxed_slacks": max(res[v]["sizes"], default=0),
            "answers_relaxed": sum(s["status"] == "relaxed" for s in steps),
            "max_violation": round(max((s["violation"] for s in steps), default=0.0), 4),
        }
    base, new = report["per_obstacle"], report["per_circle"]
    if base["relaxed_steps"]["n"] and new["relaxed_steps"]["n"]:
        report["ratio_relaxed_p50"] = round(base["relaxed_steps"]["p50"]
                                            / new["relaxed_steps"]["p50"], 2)
    report["ratio_all_p99"] = round(base["all"]["p99"] / new["all"]["p99"], 2)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
