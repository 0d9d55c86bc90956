"""Lifting + EDMD fitting of 236,250 transitions at 72 lifted dims (paper: 0.59 s).

Compares, in one process and on one core:
  * ``paper_loop``: the formula as written, X = 1/T sum psi' (outer) psi, Y = 1/T sum psi (outer)
    psi over every transition (full (p+m) x (p+m) K including the command rows), K = X pinv(Y);
  * ``paper_dense``: the same formula with the whole lifted data matrix materialised and the sums
    done as two matrix products (memory grows with the data);
  * ``koopnav``: the service's streaming path (chunked lifting into one reused buffer, the sums
    formed in place, state rows only, equilibrated pinv), whose memory does not depend on the
    number of transitions;
  * ``koopnav_compact``: the previous streaming path (each chunk's transitions copied into a
    compact psi and target before the products), the baseline of the speed-up.

Growth (same process, one BLAS thread via threadpoolctl): ``curve_transitions`` is the lift + fit
time and the tracemalloc peak against the number of transitions (1x..8x of 236,250 at 72 dims),
``curve_dim`` the time against the lifted dimension (dictionaries of section V-C) at 1x; the PNG
next to the JSON plots both.

Usage: python benchmarks/bench_fit.py [--out bench-results/fit.json] [--repeats 3]
       [--multipliers 1,2,4,8] [--skip-loop]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import json
import time
import tracemalloc
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from service.koopman.edmd import GramAccumulator
from service.koopman.models.lifted import accumulate_lifted
from service.koopman.observables import Lifting, paper_lifting

N_STATE, WINDOW = 8, 16
PAPER_TRANSITIONS = 236_250
CHUNK = 512


def make_data(n_windows: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Window-shaped random data with walking-like scales (the fit's input, made up front)."""
    rng = np.random.default_rng(seed)
    scale = np.array([1.0, 0.5, 1.0, 0.5, 0.2, 0.5, 0.7, 0.7])
    x = rng.normal(size=(n_windows, WINDOW, N_STATE)) * scale
    return x, rng.normal(size=(n_windows, WINDOW - 1, 3))


def windows(data: tuple[np.ndarray, np.ndarray], chunk: int = CHUNK) -> Iterator[tuple]:
    x, u = data
    for c0 in range(0, x.shape[0], chunk):
        yield x[c0 : c0 + chunk], u[c0 : c0 + chunk]


def koopnav(data: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    lift = paper_lifting(3, True, True)
    acc = accumulate_lifted(lift, N_STATE, windows(data))
    return acc.solve()


def koopnav_compact(data: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The streaming path before issue 16: compact copies of psi and the targets per chunk."""
    lift = paper_lifting(3, True, True)
    p = lift.dim(N_STATE)
    acc = GramAccumulator(p + 3, p)
    for x, u in windows(data):
        w, L = x.shape[:2]
        xt = np.ascontiguousarray(np.moveaxis(x, 2, 0)).reshape(N_STATE, w * L)
        phi = lift.transform_t(xt).reshape(p, w, L)
        psi = np.empty((p + 3, w, L - 1))
        psi[:p] = phi[:, :, :-1]
        psi[p:] = np.moveaxis(u, 2, 0)
        acc.update_t(psi.reshape(p + 3, -1), phi[:, :, 1:].reshape(p, -1))
    return acc.solve()


def fit_with(lift: Lifting):
    def fit(data: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        return accumulate_lifted(lift, N_STATE, windows(data)).solve()

    return fit


def _dense_rows(data: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    lift = paper_lifting(3, True, True)
    psi, psi_next = [], []
    for x, u in windows(data):
        w = x.shape[0]
        phi = lift.transform(x.reshape(-1, N_STATE)).reshape(w, WINDOW, -1)
        uu = np.concatenate([u, u[:, -1:]], axis=1)  # u_{t+1} of the last step: hold
        full = np.concatenate([phi, uu], axis=2)
        psi.append(full[:, :-1].reshape(-1, full.shape[2]))
        psi_next.append(full[:, 1:].reshape(-1, full.shape[2]))
    return np.concatenate(psi), np.concatenate(psi_next)


def paper_dense(data: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    psi, psi_next = _dense_rows(data)
    T = psi.shape[0]
    X = psi_next.T @ psi / T
    Y = psi.T @ psi / T
    return X @ np.linalg.pinv(Y)


def paper_loop(data: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    psi, psi_next = _dense_rows(data)
    T = psi.shape[0]
    X = np.zeros((psi.shape[1], psi.shape[1]))
    Y = np.zeros_like(X)
    for t in range(T):
        X += np.outer(psi_next[t], psi[t])
        Y += np.outer(psi[t], psi[t])
    return (X / T) @ np.linalg.pinv(Y / T)


def measure(fn, data: tuple[np.ndarray, np.ndarray], repeats: int) -> dict[str, float]:
    """Best/median seconds, and the peak memory the fit allocates beyond its input."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(data)
        times.append(time.perf_counter() - t0)
    tracemalloc.start()
    fn(data)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return {
        "seconds_best": min(times),
        "seconds_median": float(np.median(times)),
        "peak_mib": peak / 2**20,
    }


def blas_floor(n: int, d: int, repeats: int) -> dict[str, float]:
    """The two products every EDMD fit of n transitions at d lifted dims must form, alone, on
    data already lifted: the Gram psi psi^T (d x d) and the cross sum psi'_state psi^T
    ((d - 3) x d), float64, on this process's BLAS threads (one here). No lifting, no copies,
    no solve: a lower bound for ``koopnav`` on this machine (the issue's 0.1 s goal is below it
    wherever this exceeds 0.1 s)."""
    rng = np.random.default_rng(1)
    psi = rng.normal(size=(d, n))
    nxt = rng.normal(size=(d - 3, n))
    gram, cross = np.inf, np.inf
    for _ in range(max(repeats, 3)):
        t0 = time.perf_counter()
        _ = psi @ psi.T
        t1 = time.perf_counter()
        _ = nxt @ psi.T
        t2 = time.perf_counter()
        gram, cross = min(gram, t1 - t0), min(cross, t2 - t1)
    return {"seconds_best": gram + cross, "gram_seconds": gram, "cross_seconds": cross,
            "gflops_cross": 2.0 * (d - 3) * d * n / cross / 1e9}


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    ct, cd = res["curve_transitions"], res["curve_dim"]
    a.plot([r["transitions"] for r in ct], [r["seconds_best"] for r in ct], "o-", label="time [s]")
    a.set_xlabel("transitions (72 dims)")
    a.set_ylabel("lift + fit [s], one core")
    a2 = a.twinx()
    a2.plot([r["transitions"] for r in ct], [r["peak_mib"] for r in ct], "s--", color="C1")
    a2.set_ylabel("tracemalloc peak [MiB]", color="C1")
    a2.set_ylim(bottom=0)
    a.set_ylim(bottom=0)
    a.set_title("fit time and memory against data")
    b.plot([r["lift_dim"] for r in cd], [r["seconds_best"] for r in cd], "o-")
    b.set_xlabel("lift dimension (features incl. 3 commands)")
    b.set_ylabel("lift + fit [s], 236,250 transitions")
    b.set_ylim(bottom=0)
    b.set_title("fit time against lift dimension")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


DIM_CURVE = [(1, False, False), (2, False, False), (3, False, False), (3, True, False),
             (3, True, True), (4, True, True), (5, True, True), (6, True, True)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench-results/fit.json")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--multipliers", default="1,2,3,4,5,6,7,8")
    ap.add_argument("--skip-loop", action="store_true", help="skip the slow literal loop")
    args = ap.parse_args()
    n_windows = PAPER_TRANSITIONS // (WINDOW - 1)
    assert n_windows * (WINDOW - 1) == PAPER_TRANSITIONS
    lift_dim = paper_lifting(3, True, True).dim(N_STATE) + 3
    with threadpool_limits(limits=1):
        res: dict[str, object] = {
            "transitions": PAPER_TRANSITIONS,
            "lift_dim": lift_dim,
            "threads": 1,
            "blas": [(i["internal_api"], i["num_threads"]) for i in threadpool_info()],
        }
        data = make_data(n_windows)
        res["koopnav"] = measure(koopnav, data, args.repeats)
        res["koopnav_compact"] = measure(koopnav_compact, data, args.repeats)
        res["blas_floor"] = blas_floor(PAPER_TRANSITIONS, lift_dim, args.repeats)
        res["paper_dense"] = measure(paper_dense, data, args.repeats)
        if not args.skip_loop:
            res["paper_loop"] = measure(paper_loop, data, 1)
        # Same answer (state rows): the methods solve the same least-squares problem.
        K_ours, K_dense = koopnav(data), paper_dense(data)
        p = lift_dim - 3
        res["max_abs_diff_state_rows"] = float(np.max(np.abs(K_ours - K_dense[:p])))
        res["max_abs_diff_vs_compact"] = float(np.max(np.abs(K_ours - koopnav_compact(data))))
        # Y is ill-conditioned (cond ~4e10 here), so K differs in its last digits between
        # summation orders; the least-squares cost J(K) each K reaches is the sharp comparison.
        psi, nxt = _dense_rows(data)
        Y, X = psi.T @ psi, nxt[:, :p].T @ psi
        cyy, T = float(np.sum(nxt[:, :p] ** 2)), psi.shape[0]
        del psi, nxt

        def cost(K: np.ndarray) -> float:
            return float((np.trace(K @ Y @ K.T) - 2 * np.trace(X @ K.T) + cyy) / T)

        res["cond_Y"] = float(np.linalg.cond(Y))
        res["rel_cost_diff_vs_dense"] = abs(cost(K_ours) - cost(K_dense[:p])) / cost(K_dense[:p])
        base = res["koopnav"]["seconds_best"]  # type: ignore[index]
        res["ratio_paper_dense_over_koopnav"] = res["paper_dense"]["seconds_best"] / base  # type: ignore[index]
        res["ratio_compact_over_koopnav"] = res["koopnav_compact"]["seconds_best"] / base  # type: ignore[index]
        res["ratio_koopnav_over_blas_floor"] = base / res["blas_floor"]["seconds_best"]  # type: ignore[index]
        if "paper_loop" in res:
            res["ratio_paper_loop_over_koopnav"] = res["paper_loop"]["seconds_best"] / base  # type: ignore[index]
        del data
        curve = []
        for k in (int(v) for v in args.multipliers.split(",")):
            d = make_data(k * n_windows, seed=k)
            r = measure(koopnav, d, max(1, args.repeats - 1))
            del d
            curve.append({"multiplier": k, "transitions": k * PAPER_TRANSITIONS, **r})
            print(curve[-1], flush=True)
        res["curve_transitions"] = curve
        data = make_data(n_windows)
        dims = []
        for deg, cross, trig in DIM_CURVE:
            lift = paper_lifting(deg, cross, trig)
            r = measure(fit_with(lift), data, args.repeats)
            dims.append({"poly_degree": deg, "cross": cross, "trig": trig,
                         "lift_dim": lift.dim(N_STATE) + 3, **r})
            print(dims[-1], flush=True)
        res["curve_dim"] = dims
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    plot(res, out.with_suffix(".png"))
    print(json.dumps({k: v for k, v in res.items() if not k.startswith("curve")}, indent=2))


if __name__ == "__main__":
    main()
