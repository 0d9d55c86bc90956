"""The whole ``solve_mpc`` call against a baseline revision of the code, in one process (issue 16).

    python benchmarks/bench_mpc_ab.py BASELINE_REV benchmarks/results/mpc_ab.json [--repeats 9]

A ratio between two versions of the controller means something only when both run in the same
process over the same stretch of time: on the shared 2-core machine the same code measured
0.73 and 1.61 ms per solve in consecutive runs. So the baseline revision's ``service`` and
``models_store`` packages are exported (``git archive``) into a temporary directory, their
absolute imports renamed to ``service_base`` / ``models_store_base``, and imported beside the
working tree's packages. For each model kind (the 72-dim lifted Koopman model and
se2_koopman, fitted by each version on the same synthetic logs), horizon, obstacle count and
footprint (``bench_mpc.py``'s 0.3 m circle, and the G1's 5 circles, what a session gets by
default), the ``bench_mpc.py`` problems are solved by both versions in turn (who goes first
alternates), ``--repeats`` times each; per problem the least disturbed solve is kept
(``MPCResult.timings["total"]``), then the median over problems. Reported per case: both
medians, their ratio (working tree / baseline), and whether the two versions' answers
(commands, predicted poses, min clearance, violation) are the same bits. Writes the JSON and a
PNG of the ratios next to it.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import dataclasses
import importlib
import io
import json
import platform
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_mpc import FOOTPRINT, PATH, obstacles, states  # noqa: E402

from service.robot import G1  # noqa: E402
from tests.helpers import synthetic_trajectory  # noqa: E402

PACKAGES = ("service", "models_store")
#: (model kind, horizon, obstacles, footprint name)
CASES: tuple[tuple[str, int, int, str], ...] = tuple(
    (kind, H, n, fp) for kind in ("koopman", "se2_koopman")
    for H, n, fp in ((12, 40, "circle"), (8, 10, "circle"), (12, 0, "circle"), (24, 40, "circle"),
                     (12, 40, "g1"), (8, 20, "g1")))


def export_baseline(rev: str, into: Path) -> str:
    """``service`` and ``models_store`` of ``rev`` under ``into`` as ``<name>_base``; returns
    the full commit id."""
    commit = subprocess.run(["git", "rev-parse", "--verify", f"{rev}^{{commit}}"], cwd=ROOT,
                            check=True, capture_output=True, text=True).stdout.strip()
    tar = subprocess.run(["git", "archive", "--format=tar", commit, *PACKAGES], cwd=ROOT,
                         check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as t:
        t.extractall(into, filter="data")
    names = "|".join(PACKAGES)
    imports = re.compile(rf"\b(from|import) ({names})\b")
    for pkg in PACKAGES:
        for path in (into / pkg).rglob("*.py"):
            path.write_text(imports.sub(r"\1 \2_base", path.read_text()))
        (into / pkg).rename(into / f"{pkg}_base")
    return commit


@dataclasses.dataclass
class Side:
    """One version's solve function and its requests for one case."""

    solve: Callable[[Any], Any]
    requests: list[Any]


def build_side(pkg: str, kind: str, horizon: int, n_obstacles: int, footprint: str) -> Side:
    """The case's problems with ``pkg``'s own classes (a model fitted by that version)."""
    mod: Callable[[str], Any] = lambda name: importlib.import_module(f"{pkg}.{name}")  # noqa: E731
    spec_m, problem, geom = mod("koopman.spec"), mod("mpc.problem"), mod("geometry")
    traj_cls = mod("koopman.trajectory").Trajectory
    trajs = [traj_cls(**{f.name: getattr(t, f.name) for f in dataclasses.fields(t)})
             for t in (synthetic_trajectory(i, duration=60.0) for i in range(6))]
    ds = spec_m.DatasetSpec(dt=0.5, window=16, window_stride=5, validation_fraction=0.0)
    spec = (spec_m.ModelSpec(kind="koopman", poly_degree=3, cross=True, trig=True, phase=True)
            if kind == "koopman" else spec_m.ModelSpec(kind=kind, phase=True))
    model = mod("koopman.fitting").run_fit(trajs, spec, ds).model

    def convert(o: Any) -> Any:
        return getattr(geom, type(o).__name__)(
            **{f.name: getattr(o, f.name) for f in dataclasses.fields(o)})

    obs = tuple(convert(o) for o in obstacles(n=n_obstacles)) if n_obstacles else ()
    circles = FOOTPRINT if footprint == "circle" else G1.footprint
    fp = tuple(problem.FootprintCircle(c.offset, c.radius) for c in circles)
    base = problem.MPCRequest(model=model, state=np.zeros(7), reference=PATH, obstacles=obs,
                              footprint=fp, horizon=horizon, speed=0.5, solver="daqp")
    reqs = [dataclasses.replace(base, state=st, last_command=np.array(st[3:6]))
            for st in states(10)]
    return Side(mod("mpc.controller").solve_mpc, reqs)


def _check_separate(tmp: str) -> None:
    """The baseline's modules come from the export and the working tree's from the checkout
    (a missed import rename would compare the working tree with itself)."""
    for name, module in list(sys.modules.items()):
        path = getattr(module, "__file__", None) or ""
        base = name.split(".")[0] in {f"{p}_base" for p in PACKAGES}
        if base != path.startswith(tmp) and name.split(".")[0] in {
                *PACKAGES, *(f"{p}_base" for p in PACKAGES)}:
            raise SystemExit(f"module {name} was loaded from {path}: the baseline export "
                             "is mixed with the working tree")


def _answer(res: Any) -> bytes:
    return (np.asarray(res.commands).tobytes() + np.asarray(res.predicted).tobytes()
            + np.float64(res.min_clearance).tobytes() + np.float64(res.violation).tobytes())


def measure(sides: dict[str, Side], repeats: int) -> dict[str, Any]:
    for side in sides.values():
        for r in side.requests:
            side.solve(r)  # warm-up: caches per (model, horizon) and obstacle tuple
    names = list(sides)
    n = len(sides[names[0]].requests)
    per = {p: np.full((n, repeats), np.inf) for p in names}
    same = True
    for k in range(repeats):
        for i in range(n):
            answers = []
            for p in (names if (i + k) % 2 == 0 else names[::-1]):
                res = sides[p].solve(sides[p].requests[i])
                per[p][i, k] = res.timings["total"]
                answers.append(_answer(res))
            same = same and answers[0] == answers[1]
    med = {p: float(np.median(per[p].min(axis=1))) for p in names}
    return {"baseline_ms": med["service_base"], "working_tree_ms": med["service"],
            "ratio": med["service"] / med["service_base"], "same_bits": bool(same),
            "problems": n, "repeats": repeats}


def plot(report: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = report["cases"]
    labels = list(cases)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.barh(range(len(labels)), [cases[c]["ratio"] for c in labels],
            color=["tab:green" if cases[c]["same_bits"] else "tab:orange" for c in labels])
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    ax.axvline(1.0, color="k", lw=0.8)
    ax.set_xlabel(f"solve_mpc time, working tree / {report['baseline'][:10]} (same process)")
    ax.set_title("green: the same answers bit for bit")
    ax.invert_yaxis()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("baseline", help="a git revision (commit, branch, tag)")
    ap.add_argument("out", type=Path)
    ap.add_argument("--repeats", type=int, default=9)
    args = ap.parse_args()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        commit = export_baseline(args.baseline, Path(tmp))
        sys.path.insert(0, tmp)
        report: dict[str, Any] = {
            "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
            "baseline": commit, "cases": {}}
        for kind, H, n_obs, fp in CASES:
            sides = {p: build_side(p, kind, H, n_obs, fp) for p in ("service_base", "service")}
            _check_separate(tmp)
            r = measure(sides, max(args.repeats, 1))
            name = f"{kind} H={H} obstacles={n_obs} footprint={fp}"
            report["cases"][name] = r
            print(f"{name:46s} baseline {r['baseline_ms']:6.3f} ms  now {r['working_tree_ms']:6.3f}"
                  f" ms  ratio {r['ratio']:.3f}  same bits {r['same_bits']}", flush=True)
    report["wall_s"] = time.perf_counter() - t0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    plot(report, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
