"""Lifting + EDMD fitting of 236,250 transitions at 72 lifted dims (paper: 0.59 s).

Compares, in one process and on one core:
  * ``paper_loop``: the formula as written, X = 1/T sum psi' (outer) psi, Y = 1/T sum psi (outer)
    psi over every transition (full (p+m) x (p+m) K including the command rows), K = X pinv(Y);
  * ``paper_dense``: the same formula with the whole lifted data matrix materialised and the sums
    done as two matrix products (memory grows with the data);
  * ``koopnav``: the service's streaming path (chunked lifting, state rows only, equilibrated
    pinv), whose memory does not depend on the number of transitions.

Usage: python benchmarks/bench_fit.py [--out bench-results/fit.json] [--repeats 3]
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

from service.koopman.models.lifted import accumulate_lifted
from service.koopman.observables import paper_lifting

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="bench-results/fit.json")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-loop", action="store_true", help="skip the slow literal loop")
    args = ap.parse_args()
    n_windows = PAPER_TRANSITIONS // (WINDOW - 1)
    assert n_windows * (WINDOW - 1) == PAPER_TRANSITIONS
    lift_dim = paper_lifting(3, True, True).dim(N_STATE) + 3
    res: dict[str, object] = {
        "transitions": PAPER_TRANSITIONS,
        "lift_dim": lift_dim,
        "threads": os.environ["OPENBLAS_NUM_THREADS"],
    }
    data = make_data(n_windows)
    res["koopnav"] = measure(koopnav, data, args.repeats)
    res["koopnav_2x_data"] = measure(koopnav, make_data(2 * n_windows, seed=1), 1)
    res["paper_dense"] = measure(paper_dense, data, args.repeats)
    if not args.skip_loop:
        res["paper_loop"] = measure(paper_loop, data, 1)
    # Same answer (state rows): the methods solve the same least-squares problem.
    K_ours, K_dense = koopnav(data), paper_dense(data)
    p = lift_dim - 3
    res["max_abs_diff_state_rows"] = float(np.max(np.abs(K_ours - K_dense[:p])))
    base = res["koopnav"]["seconds_best"]  # type: ignore[index]
    res["ratio_paper_dense_over_koopnav"] = res["paper_dense"]["seconds_best"] / base  # type: ignore[index]
    if "paper_loop" in res:
        res["ratio_paper_loop_over_koopnav"] = res["paper_loop"]["seconds_best"] / base  # type: ignore[index]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
