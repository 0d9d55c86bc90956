"""``koopnav-sim demo``: the end-to-end run a newcomer does first (paper section VI).

1. A service: ``--server URL``, or ``python -m service`` started here on 127.0.0.1 at a free
   port with its store in ``OUT/store`` (stopped at the end, also on errors).
2. A dataset: ``koopnav-sim collect`` into ``OUT/dataset`` (section V-B; reused when the same
   collection config is already there), via
   :func:`sim_client.experiments.common.collected_dataset`.
3. Two fits through the service: the paper's Koopman PA model (Poly3+Cross+Trig, phase
   augmented, spectral clipping; section V-C; fitted on one-step windows, :data:`DEMO_MODELS`)
   and the SE(2)-structured model (docs/models.md).
4. Closed loop (section VI-D): ``corridor_70`` and ``maze_90`` with each model
   (:func:`sim_client.nav.navigate.navigate`).
5. ``OUT/demo.md`` + PNGs: the Koopman model's eigenvalues before and after clipping (from
   ``GET /v1/models/{id}`` ``eigenvalues``), its multi-step prediction error on held-out
   trajectories and a held-out constant-command rollout (section VI-B, Fig. 4/5), and the robot's
   path through each map.

Sized for a 2-core machine: the defaults (20 x 60 s of data, 4 episodes) take a few minutes.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from sim_client.client import ServiceClient
from sim_client.errors import ConfigError
from sim_client.experiments.common import (
    MODELS,
    collected_dataset,
    episode_trace,
    fit_models,
    logger,
)
from sim_client.experiments.plots import plot_paths
from sim_client.experiments.rollouts import ConstantCommand, constant_rollouts, simulate_constant
from sim_client.nav.navigate import NavRun, navigate
from sim_client.nav.verdict import verdict

#: The paper's Koopman PA fitted on one-step windows (``koopman_pa_w2``, see
#: experiments.common) and the structured model: with the default footprint and margin both go
#: through both maps without touching a wall. The default-window Koopman PA does not (measured
#: for issue 13: 1 and 6 contact ticks in corridor_70 and maze_90; ``--models koopman_pa,...``).
DEMO_MODELS: tuple[str, ...] = ("koopman_pa_w2", "se2_koopman")
DEMO_MAPS: tuple[str, ...] = ("corridor_70", "maze_90")


@dataclass(frozen=True)
class DemoConfig:
    """Settings of ``koopnav-sim demo``."""

    out: Path
    server: str | None = None
    trajectories: int = 20
    duration_s: float = 60.0
    seed: int = 0
    workers: int = 2
    maps: tuple[str, ...] = DEMO_MAPS
    models: tuple[str, ...] = DEMO_MODELS
    episode_seed: int = 0
    assets: str | None = None
    progress: bool = True
    server_start_timeout_s: float = 60.0


_log = logger("demo")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def local_service(store: Path, timeout_s: float = 60.0) -> Iterator[str]:
    """``python -m service`` on 127.0.0.1 at a free port; yields its URL, stops it after.

    The server's output goes to ``store/../service.log`` (quoted in the error if it dies).
    """
    store.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    log_path = store.parent / "service.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service", "--host", "127.0.0.1", "--port", str(port),
             "--store", str(store)],
            stdout=log, stderr=subprocess.STDOUT,
            # One BLAS thread: the simulator shares the two cores with the fit worker.
            env={**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")},
        )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + timeout_s
        while True:  # bounded by the deadline
            if proc.poll() is not None:
                raise ConfigError(f"the service exited at start: "
                                  f"{log_path.read_text(errors='replace')[-1500:]}")
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(url + "/healthz", timeout=1.0).status_code == 200:
                    break
            if time.monotonic() > deadline:
                raise ConfigError(f"the service did not come up in {timeout_s:.0f} s "
                                  f"(log: {log_path})")
            time.sleep(0.2)
        _log(f"service started at {url} (pid {proc.pid}, store {store})")
        yield url
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)


def _complex(values: list[list[float | None]] | None) -> np.ndarray:
    return np.array([complex(v[0] or 0.0, v[1] or 0.0) for v in values or []])


def plot_eigenvalues(models: dict[str, dict[str, Any]], path: Path) -> None:
    """Each model's lifted A eigenvalues before and after spectral clipping, one panel per model
    that has eigenvalues, with the unit circle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = {label: m for label, m in models.items() if m.get("eigenvalues")}
    fig, axes = plt.subplots(1, max(len(shown), 1), figsize=(4.6 * max(len(shown), 1), 4.6),
                             dpi=100, squeeze=False)
    th = np.linspace(0, 2 * np.pi, 200)
    styles: tuple[tuple[str, dict[str, Any]], ...] = (
        ("before", dict(marker="x", color="tab:red", s=20)),
        ("after", dict(marker="o", facecolors="none", edgecolors="tab:blue", s=22)))
    for ax, (label, model) in zip(axes[0], shown.items(), strict=False):
        eig = model["eigenvalues"]
        ax.plot(np.cos(th), np.sin(th), color="0.6", lw=0.8, label="unit circle")
        for key, style in styles:
            z = _complex(eig.get(key))
            if len(z):
                ax.scatter(z.real, z.imag, label=f"{key} clipping (max |λ| "
                           f"{np.abs(z).max():.4f})", **style)
        ax.set_aspect("equal")
        ax.set_xlabel("Re λ")
        ax.set_ylabel("Im λ")
        ax.set_title(f"{label}: eigenvalues of A ({clipping_text(model.get('clipping'))})",
                     fontsize=8)
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def clipping_text(clip: dict[str, Any] | None) -> str:
    """What spectral clipping did, in words: how many eigenvalues were outside the unit circle,
    how far (the spectral radius before, with enough digits to see it above 1) and how much A
    moved. ``"4 eigenvalues clipped, radius 1.000 -> 1.000"`` read as a no-op."""
    if not clip:
        return "no spectral clipping"
    n = int(clip.get("clipped") or 0)
    before = float(clip.get("spectral_radius_before", float("nan")))
    after = float(clip.get("spectral_radius_after", float("nan")))
    if n == 0:
        return f"stable as fitted (spectral radius {before:.4f}), nothing clipped"
    change = clip.get("frobenius_change")
    moved = f", A changed by {change:.3g} (Frobenius)" if change is not None else ""
    return (f"{n} eigenvalue{'s' if n != 1 else ''} outside the unit circle (largest "
            f"|λ| = 1 + {before - 1:.2g}) moved onto it (radius now {after:.6f}){moved}")


def plot_prediction(models: dict[str, dict[str, Any]], const: dict[str, Any],
                    truth: dict[str, Any], path: Path) -> None:
    """Left: multi-step position RMSE on the held-out windows (mean +- std, from the fit's
    metrics); right: the held-out constant-command rollout against the simulated truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.8), dpi=90)
    for label, m in models.items():
        met = m.get("metrics") or {}
        r = np.asarray(met.get("rollout_rmse_pos") or [], float)
        if len(r):
            sd = np.asarray(met.get("rollout_rmse_pos_std") or np.zeros_like(r), float)
            k = np.arange(1, len(r) + 1)
            a1.plot(k, r, marker="o", ms=3, label=label)
            a1.fill_between(k, r - sd, r + sd, alpha=0.15)
    a1.set_xlabel("prediction step (0.5 s)")
    a1.set_ylabel("position RMSE (m)")
    a1.set_title("held-out windows", fontsize=8)
    a1.legend(fontsize=7)
    a2.plot(truth["px"], truth["py"], color="k", lw=1.5, label="simulated G1")
    for label, r in const["models"].items():
        a2.plot(r["px"], r["py"], marker=".", label=label)
    a2.set_aspect("equal")
    a2.set_title("constant command, 12 steps from the same state", fontsize=8)
    a2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run_demo(cfg: DemoConfig) -> dict[str, Any]:
    """The whole demo (see the module docstring); returns the report dict."""
    cfg.out.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        server = cfg.server or stack.enter_context(
            local_service(cfg.out / "store", cfg.server_start_timeout_s))
        return _demo(cfg, server)


def _episodes(cfg: DemoConfig, server: str, ids: dict[str, str], t0: float
              ) -> list[dict[str, Any]]:
    """Step 4: every map with every model, one episode each (the paths kept for the plots)."""
    episodes: list[dict[str, Any]] = []
    plan = [(sc, k) for sc in cfg.maps for k in cfg.models]
    for n, (sc, key) in enumerate(plan, 1):
        d = cfg.out / "episodes" / f"{sc}_{key}"
        run = NavRun(server=server, model_id=ids[key], scenario=sc, seed=cfg.episode_seed,
                     out=d, assets=cfg.assets)  # the CLI defaults: measured footprint, margin
        s = navigate(run)
        s.pop("config", None)
        v = verdict(s)
        incidents = s.pop("incident_log")
        trace = episode_trace(d).round(3).tolist()
        s.update(model_key=key, footprint_arg=run.footprint, trace=trace,
                 path=[row[:2] for row in trace], verdict=v,
                 incidents_kinds=sorted({i["kind"] for i in incidents}))
        episodes.append(s)
        _log(f"[4/4] episode {n}/{len(plan)} {sc} {MODELS[key][0]}: {v} ({s['outcome']} in "
             f"{s['time_s']:.1f} s, max violation {s['max_violation']:.3f} m; footprint "
             f"{s['footprint']}, margin {s['margin']:g} m) ({time.perf_counter() - t0:.0f} s)")
    return episodes


def _figures(cfg: DemoConfig, info: dict[str, dict[str, Any]], const: dict[str, Any],
             truth: dict[str, Any], episodes: list[dict[str, Any]]) -> dict[str, str]:
    """The PNGs (name -> file): eigenvalues (when a model has them), prediction, paths."""
    pngs = {"prediction": "prediction.png"}
    if any(m.get("eigenvalues") for m in info.values()):
        plot_eigenvalues(info, cfg.out / "eigenvalues.png")
        pngs["eigenvalues"] = "eigenvalues.png"
    plot_prediction(info, const, truth, cfg.out / "prediction.png")
    for sc in cfg.maps:
        plot_paths(sc, NavRun.footprint, [e for e in episodes if e["scenario"] == sc],
                   cfg.out / f"path_{sc}.png")
        pngs[f"path_{sc}"] = f"path_{sc}.png"
    return pngs


def _demo(cfg: DemoConfig, server: str) -> dict[str, Any]:
    t0 = time.perf_counter()
    _log(f"[1/4] dataset: {cfg.trajectories} x {cfg.duration_s:g} s")
    logs = collected_dataset(cfg.out, None, _log, trajectories=cfg.trajectories,
                             duration_s=cfg.duration_s, seed=cfg.seed, workers=cfg.workers,
                             assets=cfg.assets, progress=cfg.progress)
    _log(f"[2/4] fitting {', '.join(MODELS[k][0] for k in cfg.models)}")
    ids = fit_models(server, cfg.models, logs, _log, progress=cfg.progress)
    labels = {MODELS[k][0]: ids[k] for k in cfg.models}
    with ServiceClient(server) as client:
        info = {label: client.model(mid) for label, mid in labels.items()}
        _log("[3/4] held-out constant-command trajectory and model rollouts")
        cc = ConstantCommand()
        truth = simulate_constant(cc, cfg.assets)
        const = constant_rollouts(client, truth, cc, labels, float(info[next(iter(info))]["dt"]))
    episodes = _episodes(cfg, server, ids, t0)
    pngs = _figures(cfg, info, const, truth, episodes)
    report = {
        "server": server, "models": labels, "dataset": str(logs),
        "clipping": {label: m.get("clipping") for label, m in info.items()},
        "metrics": {label: {k: (m.get("metrics") or {}).get(k)
                            for k in ("rmse_phys", "rmse_pos", "rollout_rmse_pos")}
                    for label, m in info.items()},
        "constant_pos_error": {label: r["pos_error"] for label, r in const["models"].items()},
        "episodes": [{k: v for k, v in e.items() if k not in ("path", "trace")}
                     for e in episodes],
        "footprint": NavRun.footprint, "margin": NavRun.margin,
        "collision_free": sum(bool(e["collision_free_success"]) for e in episodes),
        "pngs": pngs, "wall_s": time.perf_counter() - t0,
    }
    (cfg.out / "demo.json").write_text(json.dumps(report, indent=1, default=str) + "\n")
    (cfg.out / "demo.md").write_text(markdown(report, cfg))
    _log(f"done in {report['wall_s']:.0f} s: {collision_free_line(report)}; "
         f"{cfg.out / 'demo.md'}")
    return report


def collision_free_line(report: dict[str, Any]) -> str:
    """The demo's safety summary: ``N of M episodes collision-free`` (goal reached, no fall,
    no robot-wall contact), with the footprints and margins the MPC used."""
    eps = report["episodes"]
    n = sum(bool(e["collision_free_success"]) for e in eps)
    used = ", ".join(sorted({f"footprint {e['footprint']} margin {e['margin']:g} m"
                             for e in eps}))
    return f"{n} of {len(eps)} episodes collision-free ({used})"


def markdown(report: dict[str, Any], cfg: DemoConfig) -> str:
    """The demo's report page."""
    lines = ["# koopnav demo", "",
             f"Dataset {cfg.trajectories} x {cfg.duration_s:g} s (`{report['dataset']}`), "
             f"service {report['server']}, wall time {report['wall_s']:.0f} s.", "",
             "## Models (paper section V-C; 0.5 s step)", "",
             "| model | id | one-step RMSE phys | 1-step / last-step rollout pos RMSE (m) | "
             "clipping |", "|---|---|---|---|---|"]
    for label, mid in report["models"].items():
        met = report["metrics"][label]
        roll = met.get("rollout_rmse_pos") or []
        clip = report["clipping"].get(label) or {}
        rad = clipping_text(clip) if clip else "-"
        one = f"{met['rmse_phys']:.4f}" if met.get("rmse_phys") is not None else "-"
        rr = f"{roll[0]:.3f} / {roll[-1]:.3f} ({len(roll)} steps)" if roll else "-"
        lines.append(f"| {label} | `{mid}` | {one} | {rr} | {rad} |")
    lines += [""]
    if "eigenvalues" in report["pngs"]:
        lines += ["![eigenvalues](eigenvalues.png)", ""]
    eps = report["episodes"]
    lines += ["![prediction](prediction.png)", "", "## Navigation (paper section VI-D)", "",
              f"**{collision_free_line(report)}.** Verdict: collision-free = goal reached in "
              "the time limit, no fall, no MuJoCo robot-wall contact; touched the walls N "
              "ticks = goal reached with N 50 Hz ticks of contact.", "",
              "| map | model | verdict | footprint | margin (m) | outcome | time (s) | "
              "mean / max violation (m) | contact ticks | recoveries |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for e in eps:
        lines.append(f"| {e['scenario']} | {MODELS[e['model_key']][0]} | **{e['verdict']}** | "
                     f"{e['footprint']} | {e['margin']:g} | {e['outcome']} | "
                     f"{e['time_s']:.1f} | {e['mean_violation']:.4f} / "
                     f"{e['max_violation']:.4f} | {e['contacts']} | "
                     f"{e.get('recoveries', 0)} |")
    lines.append("")
    lines += [f"![{k}]({v})" for k, v in report["pngs"].items() if k.startswith("path_")]
    return "\n".join(lines) + "\n"
