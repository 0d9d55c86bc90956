"""Same answers before and after a performance change (issue 16): dump, then compare.

    python benchmarks/compare_solutions.py dump before.npz     # on the old code
    python benchmarks/compare_solutions.py dump after.npz      # on the new code
    python benchmarks/compare_solutions.py compare before.npz after.npz
    python benchmarks/compare_solutions.py solvers after.npz [--json out.json]   # DAQP vs OSQP

96 fixed problems: the Koopman-PA (72-dim) and se2_koopman models of ``profile_mpc.py``,
H = 4 and 12, 0 and 40 obstacles, DAQP and OSQP, 6 robot states each. ``compare`` reports the
problems whose status or iteration count differ and the largest absolute difference of the
commands, predictions, min clearance, violation and cost; exit 1 if any status differs or
any commands differ by more than ``--tol``. ``solvers`` compares DAQP against OSQP on the same
problems of one dump (status, feasibility: violation and min clearance, cost, commands) to judge
whether DAQP is as safe as OSQP (issue 16: the API's default solver).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from profile_mpc import fit, requests

from service.mpc.controller import solve_mpc

FIELDS = ("commands", "predicted", "min_clearance", "violation", "cost")


def dump(out: Path) -> None:
    arrays: dict[str, np.ndarray] = {}
    for kind in ("koopman", "se2_koopman"):
        model = fit(kind)
        for H in (4, 12):
            for n_obs in (0, 40):
                for solver in ("daqp", "osqp"):
                    for i, r in enumerate(requests(model, 6, H=H, solver=solver,
                                                   n_obstacles=n_obs)):
                        res = solve_mpc(r)
                        key = f"{kind}/{H}/{n_obs}/{solver}/{i}"
                        arrays[f"{key}/status"] = np.array(res.status)
                        arrays[f"{key}/iterations"] = np.array(res.iterations)
                        for f in FIELDS:
                            arrays[f"{key}/{f}"] = np.asarray(getattr(res, f), dtype=float)
    np.savez(out, **arrays)  # type: ignore[arg-type]  # numpy stubs: allow_pickle in **kwds
    print(f"wrote {len(arrays) // (len(FIELDS) + 2)} problems to {out}")


def compare(a_path: Path, b_path: Path, tol: float) -> int:
    a, b = np.load(a_path), np.load(b_path)
    keys = sorted({k.rsplit("/", 1)[0] for k in a.files})
    differ = [k for k in keys if str(a[f"{k}/status"]) != str(b[f"{k}/status"])
              or int(a[f"{k}/iterations"]) != int(b[f"{k}/iterations"])]
    worst = {f: max(float(np.max(np.abs(a[f"{k}/{f}"] - b[f"{k}/{f}"]))) for k in keys)
             for f in FIELDS}
    print(f"{len(keys)} problems; status or iterations differ: {len(differ)} {differ[:5]}")
    print("largest |difference|:", {f: f"{v:.2e}" for f, v in worst.items()})
    return 1 if differ or worst["commands"] > tol else 0


def solvers(path: Path, json_out: Path | None) -> int:
    """DAQP vs OSQP per problem of one dump; exit 1 if DAQP is less safe anywhere."""
    import json

    a = np.load(path)
    keys = sorted({k.rsplit("/", 1)[0].replace("/daqp/", "/{}/") for k in a.files
                   if "/daqp/" in k})
    rows = []
    for k in keys:
        d, o = k.format("daqp"), k.format("osqp")
        rows.append({
            "problem": k.format("*"),
            "status": [str(a[f"{d}/status"]), str(a[f"{o}/status"])],
            "violation": [float(a[f"{d}/violation"]), float(a[f"{o}/violation"])],
            "min_clearance": [float(a[f"{d}/min_clearance"]), float(a[f"{o}/min_clearance"])],
            "cost": [float(a[f"{d}/cost"]), float(a[f"{o}/cost"])],
            "max_abs_command_diff": float(np.max(np.abs(a[f"{d}/commands"]
                                                        - a[f"{o}/commands"]))),
        })
    status_differ = [r for r in rows if r["status"][0] != r["status"][1]]
    less_safe = [r for r in rows if r["violation"][0] > r["violation"][1] + 1e-6
                 or r["min_clearance"][0] < min(r["min_clearance"][1], 0.0) - 1e-6]
    rel_cost = [(r["cost"][0] - r["cost"][1]) / max(abs(r["cost"][1]), 1e-9) for r in rows]
    summary = {
        "problems": len(rows),
        "status_differ": len(status_differ),
        "daqp_less_safe": len(less_safe),
        "statuses_daqp": sorted({r["status"][0] for r in rows}),
        "max_violation": [max(r["violation"][0] for r in rows),
                          max(r["violation"][1] for r in rows)],
        "min_min_clearance": [min(r["min_clearance"][0] for r in rows),
                              min(r["min_clearance"][1] for r in rows)],
        "rel_cost_daqp_minus_osqp": {"min": min(rel_cost), "max": max(rel_cost),
                                     "median": float(np.median(rel_cost))},
        "max_abs_command_diff": max(r["max_abs_command_diff"] for r in rows),
    }
    print(json.dumps(summary, indent=2))
    if json_out is not None:
        json_out.write_text(json.dumps({"summary": summary, "problems": rows}, indent=2) + "\n")
    return 1 if status_differ or less_safe else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump")
    d.add_argument("out", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    c.add_argument("--tol", type=float, default=1e-6)
    s = sub.add_parser("solvers")
    s.add_argument("path", type=Path)
    s.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if args.cmd == "dump":
        dump(args.out)
        return 0
    if args.cmd == "solvers":
        return solvers(args.path, args.json)
    return compare(args.a, args.b, args.tol)


if __name__ == "__main__":
    raise SystemExit(main())
