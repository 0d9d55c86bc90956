"""Same answers before and after a performance change (issue 16): dump, then compare.

    python benchmarks/compare_solutions.py dump before.npz     # on the old code
    python benchmarks/compare_solutions.py dump after.npz      # on the new code
    python benchmarks/compare_solutions.py compare before.npz after.npz

96 fixed problems: the Koopman-PA (72-dim) and se2_koopman models of ``profile_mpc.py``,
H = 4 and 12, 0 and 40 obstacles, DAQP and OSQP, 6 robot states each. ``compare`` reports the
problems whose status or iteration count differ and the largest absolute difference of the
commands, predictions, min clearance, violation and cost; exit 1 if any status differs or
any commands differ by more than ``--tol``.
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump")
    d.add_argument("out", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    c.add_argument("--tol", type=float, default=1e-6)
    args = ap.parse_args()
    if args.cmd == "dump":
        dump(args.out)
        return 0
    return compare(args.a, args.b, args.tol)


if __name__ == "__main__":
    raise SystemExit(main())
