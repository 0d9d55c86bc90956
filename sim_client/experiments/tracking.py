"""Open-space path tracking (paper section VI-C, Fig. 6): ``koopnav-sim track`` / ``bench-track``.

The G1 in MuJoCo (no walls) follows a closed reference loop, a square or a circle, three times,
through an MPC session that is given the path (``POST /v1/sessions`` with ``path``: no A*;
``docs/planning.md``). The episode runner is :func:`sim_client.nav.navigate.drive` (the loop
of :func:`sim_client.nav.loop.run_episode`, same client-side safety); it ends when the service
reports the path's end reached on its last segment, i.e. after the last lap.

Reference loops start at the origin heading +x and run counter-clockwise:

* ``square`` of side ``L``: from the middle of the bottom side, (0, 0) -> (L/2, 0) ->
  (L/2, L) -> (-L/2, L) -> (-L/2, 0) -> (0, 0); four 90 degree corners per lap;
* ``circle`` of radius ``R`` about (0, R), as a polygon of ``CIRCLE_SEGMENTS`` chords (the chord
  is within R (1 - cos(pi / 72)) = 0.1 % of R of the arc).

Metrics (Fig. 6 b, c), from the 50 Hz trajectory and the service's answers:

* distance from the path: at every tick, the pelvis' distance to the loop polyline (one lap;
  all laps coincide); the summary gives the mean (the paper's "average distance from path"),
  95th percentile and maximum;
* solver time per step: the service's ``solve_ms`` of each answer (mean, p50, p99, max);
* ``laps``: laps driven, from the service's ``path_remaining`` at the last answer.

By default the physics waits for every answer; ``latency=True`` (``--latency``) makes the robot
walk on the previous command while the service computes (:mod:`sim_client.nav.loop`), which
is what separates a 2 ms QP from a 1.7 s NLP on a real robot.

Nothing here imports ``service``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim_client.errors import ConfigError
from sim_client.experiments import paper
from sim_client.experiments.common import (
    MODELS,
    Registry,
    dataset_for,
    episode_path,
    fit_models,
    logger,
    read_csv,
    read_summary,
)
from sim_client.nav.loop import Episode, NavConfig, fell_and_succeeded, write_outputs
from sim_client.nav.navigate import drive
from sim_client.nav.scenarios import Scenario, validate

SHAPES: tuple[str, ...] = ("square", "circle")
CIRCLE_SEGMENTS = 72
#: default sizes: a 2 m square (8 m per lap) and a 1 m radius circle (6.3 m per lap), large
#: against the MPC's look-ahead (horizon x dt x speed = 1.6 m at the defaults)
DEFAULT_SIZE: dict[str, float] = {"square": 2.0, "circle": 1.0}


def reference_loop(shape: str, size: float) -> np.ndarray:
    """One lap (K, 2), closed (first point == last), from the origin heading +x, CCW."""
    if not (math.isfinite(size) and size > 0):
        raise ConfigError(f"--size must be > 0, got {size!r}")
    if shape == "square":
        h = size / 2.0
        return np.array([[0.0, 0.0], [h, 0.0], [h, size], [-h, size], [-h, 0.0], [0.0, 0.0]])
    if shape == "circle":
        th = -math.pi / 2 + np.linspace(0.0, 2 * math.pi, CIRCLE_SEGMENTS + 1)
        loop = np.stack([size * np.cos(th), size + size * np.sin(th)], axis=1)
        loop[-1] = loop[0]
        return loop
    raise ConfigError(f"unknown shape {shape!r} (one of {', '.join(SHAPES)})")


def repeat_laps(loop: np.ndarray, laps: int) -> np.ndarray:
    """The closed ``loop`` driven ``laps`` times, as one polyline."""
    if laps < 1:
        raise ConfigError(f"--laps must be >= 1, got {laps}")
    return np.vstack([np.tile(loop[:-1], (laps, 1)), loop[:1]])


def loop_length(loop: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(loop, axis=0), axis=1)))


def distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Euclidean distance (N,) of each point (N, 2) to the polyline ``line`` (K, 2)."""
    p = np.asarray(points, dtype=float).reshape(-1, 1, 2)
    a, b = line[:-1][None], line[1:][None]
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=2), 1e-12),
                0.0, 1.0)
    return np.min(np.linalg.norm(a + t[..., None] * ab - p, axis=2), axis=1)


@dataclass(frozen=True)
class TrackRun:
    """One tracking episode (the flags of ``koopnav-sim track``)."""

    server: str
    model_id: str
    shape: str = "square"
    size: float | None = None  # None: DEFAULT_SIZE[shape]
    laps: int = 3
    speed: float = 0.4
    horizon: int = 8
    solver: str = "daqp"
    replan_hz: float = 5.0
    deadline_s: float = 0.25
    seed: int = 0
    out: Path | None = None
    assets: str | None = None
    #: latency-faithful simulation (:mod:`sim_client.nav.loop`): the robot walks on the old
    #: command while the service computes
    latency: bool = False

    def side(self) -> float:
        return DEFAULT_SIZE[self.shape] if self.size is None else float(self.size)

    def key(self) -> dict[str, Any]:
        """What makes two runs the same episode (for resuming a benchmark)."""
        d = asdict(self)
        for k in ("server", "out", "assets"):
            d.pop(k)
        d["size"] = self.side()
        return d


def _scenario(run: TrackRun, loop: np.ndarray) -> Scenario:
    """An open-space scenario around the loop (no walls) for the simulated robot."""
    lo, hi = loop.min(axis=0) - 1.0, loop.max(axis=0) + 1.0
    length = loop_length(loop) * run.laps
    return validate({
        "name": f"track_{run.shape}",
        "bounds": [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])],
        "obstacles": [],
        "start": {"points": [loop[0].tolist(), loop[1].tolist()]},
        "goal": {"points": [loop[0].tolist(), loop[1].tolist()]},
        # twice the nominal time plus the start: a model that lags still finishes
        "time_limit_s": round(2.0 * length / run.speed + 10.0, 1),
        "footprint": "paper_one_circle",
        "goal_tolerance": 0.2,
        "speed": run.speed,
        "horizon": run.horizon,
    }, f"track_{run.shape}")


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "p50": None, "p99": None, "max": None}
    a = np.asarray(values, dtype=float)
    return {"mean": round(float(a.mean()), 3), "p50": round(float(np.percentile(a, 50)), 3),
            "p99": round(float(np.percentile(a, 99)), 3), "max": round(float(a.max()), 3)}


def _distance_metrics(rows: list[dict[str, Any]], loop: np.ndarray) -> dict[str, float | None]:
    """Each tick's pelvis distance to the loop (added to ``rows`` as ``distance``): mean,
    95th percentile and maximum (Fig. 6 b)."""
    xy = np.array([[r["px"], r["py"]] for r in rows]).reshape(-1, 2)
    dist = distance_to_polyline(xy, loop) if len(xy) else np.zeros(0)
    for r, d in zip(rows, dist, strict=True):
        r["distance"] = float(d)
    if not len(dist):
        return {"mean_distance": None, "p95_distance": None, "max_distance": None}
    return {"mean_distance": round(float(dist.mean()), 4),
            "p95_distance": round(float(np.percentile(dist, 95)), 4),
            "max_distance": round(float(dist.max()), 4)}


def _laps_driven(run: TrackRun, ep: Episode, loop: np.ndarray) -> float:
    """All laps when the goal was reached, else from the last answer's ``path_remaining``."""
    rem = [r["path_remaining"] for r in ep.replans if r.get("path_remaining") is not None]
    lap = loop_length(loop)
    return float(run.laps if ep.summary["outcome"] == "goal_reached" else
                 (run.laps * lap - rem[-1]) / lap if rem else 0.0)


def _path_session(run: TrackRun, sc: Scenario, path: np.ndarray) -> dict[str, Any]:
    """The ``POST /v1/sessions`` body that follows ``path`` (no A*)."""
    return {"model_id": run.model_id, "path": path.round(6).tolist(), "footprint": sc.footprint,
            "horizon": run.horizon, "speed": run.speed, "solver": run.solver,
            "goal_tolerance": sc.goal_tolerance}


def track(run: TrackRun) -> dict[str, Any]:
    """One episode: place the robot at the loop's start, follow ``laps`` laps, summarize."""
    if run.shape not in SHAPES:
        raise ConfigError(f"unknown shape {run.shape!r} (one of {', '.join(SHAPES)})")
    if not (run.replan_hz > 0 and run.speed > 0 and run.horizon >= 1):
        raise ConfigError("--replan-hz and --speed must be > 0, --horizon >= 1")
    loop = reference_loop(run.shape, run.side())
    path = repeat_laps(loop, run.laps)
    sc = _scenario(run, loop)
    cfg = NavConfig(model_id=run.model_id, solver=run.solver, replan_hz=run.replan_hz,
                    deadline_s=run.deadline_s,
                    first_deadline_s=max(1.0, run.deadline_s), latency=run.latency)
    end = (float(path[-1][0]), float(path[-1][1]))
    ep, rows = drive(sc, cfg, run.server, (0.0, 0.0, 0.0), end, run.seed, run.assets,
                     body=_path_session(run, sc, path))
    distance = _distance_metrics(rows, loop)
    solve = [float(r["solve_ms"]) for r in ep.replans if r.get("solve_ms") is not None]
    statuses: dict[str, int] = {}
    for r in ep.replans:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    fell, success = fell_and_succeeded(ep, rows)
    summary = {
        "success": success,
        "outcome": ep.summary["outcome"],
        "time_s": ep.summary["t_end"],
        "laps": round(_laps_driven(run, ep, loop), 3),
        **distance,
        "solve_ms": _stats(solve),
        "rtt_ms": _stats([float(r["rtt_ms"]) for r in ep.replans]),
        "statuses": statuses,
        "fell": fell,
        "incidents": len(ep.incidents),
        "replans": len(ep.replans),
        "reference_length_m": round(run.laps * loop_length(loop), 3),
        "run": run.key(),
    }
    if run.out is not None:
        write_outputs(Path(run.out), summary, ep, rows)
    return summary


# --- the benchmark ----------------------------------------------------------------------------


def _registry() -> Registry:
    """Key -> (label, fit body ``model``): Fig. 6's three models plus ours and the Integrator.

    The paper compares its Koopman model (PA, Poly3+Cross+Trig, 72 lifted dimensions) with
    Linear and MLP *without* phase augmentation. ``_w2``: the same fitted on one-step windows
    (:data:`sim_client.experiments.common.FIT_OPTIONS`).
    """
    keys = ("koopman_pa", "koopman_pa_w2", "linear_np", "linear_np_w2")
    return {
        **{k: MODELS[k] for k in keys},
        "mlp_np": ("MLP NP", {"kind": "mlp", "phase": False, "max_train_samples": 50_000}),
        "se2_koopman": MODELS["se2_koopman"],
        "integrator": MODELS["integrator"],
    }


#: models whose dynamics only the NLP (IPOPT) path can use (service.mpc.controller)
NLP_ONLY = frozenset({"mlp_np"})
DEFAULT_RUNS = ("koopman_pa", "koopman_pa_w2", "linear_np", "linear_np_w2", "mlp_np",
                "se2_koopman")


def parse_runs(items: list[str], default_solver: str) -> list[tuple[str, str]]:
    """``KEY[@SOLVER]`` -> (key, solver); the MLP defaults to ``ipopt``, the rest to
    ``default_solver``."""
    reg = _registry()
    out = []
    for item in items:
        key, _, solver = item.partition("@")
        if key not in reg:
            raise ConfigError(f"--models: unknown {key!r} (one of {', '.join(reg)})")
        solver = solver or ("ipopt" if key in NLP_ONLY else default_solver)
        if key in NLP_ONLY and solver != "ipopt":
            raise ConfigError(f"--models: {key} needs the ipopt solver (its dynamics are not "
                              "linear in a lifted space)")
        out.append((key, solver))
    if len(set(out)) != len(out):
        raise ConfigError("--models: a model/solver pair is listed twice")
    return out


@dataclass(frozen=True)
class BenchTrackConfig:
    """Settings of one ``koopnav-sim bench-track`` run."""

    server: str
    out: Path
    runs: tuple[tuple[str, str], ...] = tuple(parse_runs(list(DEFAULT_RUNS), "daqp"))
    model_ids: dict[str, str] | None = None
    shapes: tuple[str, ...] = SHAPES
    laps: int = 3
    speed: float = 0.4
    horizon: int = 8
    replan_hz: float = 5.0
    deadline_s: float = 0.25
    nlp_deadline_s: float = 30.0
    seed: int = 0
    logs: Path | None = None
    trajectories: int = 30
    duration_s: float = 60.0
    collect_seed: int = 0
    workers: int = 2
    assets: str | None = None
    progress: bool = True
    fresh: bool = False
    command: str | None = None
    latency: bool = False


def _label(key: str, solver: str) -> str:
    return f"{_registry()[key][0]} ({solver})"


def _finished(run: TrackRun) -> dict[str, Any] | None:
    """A finished episode with the same settings in ``run.out`` (summary.json is written
    last), or None."""
    s = read_summary(Path(str(run.out)))
    return s if s is not None and s.get("run") == run.key() else None


_log = logger("bench-track")


def run_bench_track(cfg: BenchTrackConfig) -> dict[str, Any]:
    """Fit (or take) the models, track every shape with every (model, solver), write
    ``tracking.{json,md}`` and the figures."""
    log = _log
    for shape in cfg.shapes:
        reference_loop(shape, DEFAULT_SIZE.get(shape, 1.0))  # a bad shape fails before fitting
    cfg.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    keys = tuple(dict.fromkeys(k for k, _ in cfg.runs))
    given = dict(cfg.model_ids or {})
    logs_dir = dataset_for(cfg, _log) if any(k not in given for k in keys) else None
    ids = fit_models(cfg.server, keys, logs_dir, log, given, cfg.progress,
                     cache=cfg.out / "models.json", registry=_registry())
    episodes = []
    plan = [(shape, key, solver) for shape in cfg.shapes for key, solver in cfg.runs]
    for n, (shape, key, solver) in enumerate(plan, 1):
        run = TrackRun(
            server=cfg.server, model_id=ids[key], shape=shape, laps=cfg.laps, speed=cfg.speed,
            horizon=cfg.horizon, solver=solver, replan_hz=cfg.replan_hz,
            deadline_s=cfg.nlp_deadline_s if solver == "ipopt" else cfg.deadline_s,
            seed=cfg.seed, out=cfg.out / "episodes" / f"{shape}_{key}_{solver}",
            assets=cfg.assets, latency=cfg.latency)
        s = None if cfg.fresh else _finished(run)
        reused = s is not None
        if s is None:
            s = track(run)
        s = {**s, "shape": shape, "model_key": key, "solver": solver,
             "label": _label(key, solver)}
        episodes.append(s)
        log(f"[{n}/{len(plan)}] {shape} {s['label']}: {s['outcome']} laps {s['laps']:.2f} "
            f"mean distance {s['mean_distance']} m, solve {s['solve_ms']['mean']} ms"
            f"{' (reused)' if reused else ''} ({time.perf_counter() - t0:.0f} s)")
    report = {"server": cfg.server, "command": cfg.command,
              "config": json.loads(json.dumps(asdict(cfg), default=str)), "model_ids": ids,
              "episodes": episodes, "wall_s": round(time.perf_counter() - t0, 1)}
    report["ratios"] = ratios(episodes)
    plot_tracking(episodes, cfg, cfg.out)
    (cfg.out / "tracking.json").write_text(json.dumps(report, indent=1) + "\n")
    (cfg.out / "tracking.md").write_text(tracking_markdown(report))
    return report


def ratios(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Per shape, each run's mean distance and mean solve time over the first ``koopman_pa``
    entry (the paper's Koopman model; with the QP solver in the default runs): what the
    paper's "25x" and "13.8 % / 35.7 %" compare."""
    out: dict[str, Any] = {}
    for shape in dict.fromkeys(e["shape"] for e in episodes):
        eps = [e for e in episodes if e["shape"] == shape]
        base = next((e for e in eps if e["model_key"] == "koopman_pa"), None)
        if base is None or not base.get("mean_distance") or not base["solve_ms"]["mean"]:
            continue
        out[shape] = {e["label"]: {
            "distance_vs_koopman": round(e["mean_distance"] / base["mean_distance"], 3)
            if e.get("mean_distance") is not None else None,
            "solve_time_vs_koopman": round(e["solve_ms"]["mean"] / base["solve_ms"]["mean"], 2)
            if e["solve_ms"]["mean"] is not None else None,
        } for e in eps}
        out[shape]["baseline"] = base["label"]
    return out


def tracking_markdown(report: dict[str, Any]) -> str:
    """``tracking.md``: the settings, the paper's Fig. 6 numbers, one row per episode, the
    ratios and the figures."""
    cfg = report["config"]
    dist, better = paper.FIG6_KOOPMAN_DISTANCE, paper.FIG6_BETTER_THAN_SECOND
    lines = ["# Open-space path tracking (paper section VI-C, Fig. 6)", ""]
    if report.get("command"):
        lines += ["```", report["command"], "```", ""]
    lines += [
        f"{cfg['laps']} laps of each loop (square side {DEFAULT_SIZE['square']:g} m, circle "
        f"radius {DEFAULT_SIZE['circle']:g} m unless changed), nominal speed {cfg['speed']} m/s, "
        f"horizon {cfg['horizon']} x 0.5 s, replanning at {cfg['replan_hz']:g} Hz (robot time; "
        + ("latency-faithful: the robot walks on the old command while each answer is "
           "computed" if cfg.get("latency") else
           "in simulation the physics waits for each answer")
        + "). Distance: pelvis to the reference loop at 50 Hz. Solve: the service's solve "
        "time per MPC step.", "",
        f"Paper (Fig. 6): Koopman {dist['square']:.3f} m (square), {dist['circle']:.3f} m "
        f"(circle), {100 * better['square']:.1f} % / {100 * better['circle']:.1f} % better "
        f"than the second best (Linear NP); MLP (NLP) > {paper.FIG6_MLP_STEP_S:g} s per step, "
        f"> {paper.FIG6_MLP_SLOWER}x Koopman.", "",
        "| shape | model (solver) | outcome | laps | mean / p95 / max distance (m) | solve ms "
        "mean / p99 / max | time (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for e in report["episodes"]:
        sm = e["solve_ms"]
        lines.append(
            f"| {e['shape']} | {e['label']} | {e['outcome']} | {e['laps']:.2f} | "
            f"{e['mean_distance']:.3f} / {e['p95_distance']:.3f} / {e['max_distance']:.3f} | "
            f"{sm['mean']} / {sm['p99']} / {sm['max']} | {e['time_s']:.1f} |")
    lines += ["", "Ratios to the paper's Koopman PA (QP) on the same shape (distance, solve "
              "time):", ""]
    for shape, r in report["ratios"].items():
        parts = [f"{k}: {v['distance_vs_koopman']}x / {v['solve_time_vs_koopman']}x"
                 for k, v in r.items() if k != "baseline"]
        lines.append(f"* {shape} (baseline {r['baseline']}): " + "; ".join(parts))
    lines += ["", "![paths](tracking_paths.png)", "", "![distance](tracking_distance.png)", "",
              "![solver time](tracking_solve_time.png)", "",
              f"Wall time {report['wall_s']:.0f} s.", ""]
    return "\n".join(lines)


def _episode_dir(out: Path, e: dict[str, Any]) -> Path:
    return out / "episodes" / f"{e['shape']}_{e['model_key']}_{e['solver']}"


def _plot_paths(plt: Any, episodes: list[dict[str, Any]], shapes: list[str],
                colour: dict[str, str], cfg: BenchTrackConfig, out: Path) -> None:
    """Fig. 6 (a): every run's path over the reference loop, one panel per shape."""
    fig, axes = plt.subplots(1, len(shapes), figsize=(4.2 * len(shapes), 4.2), dpi=90,
                             squeeze=False)
    for ax, shape in zip(axes[0], shapes, strict=True):
        loop = reference_loop(shape, DEFAULT_SIZE[shape])
        ax.plot(loop[:, 0], loop[:, 1], "k--", lw=1.5, label="reference")
        for e in (e for e in episodes if e["shape"] == shape):
            xy = episode_path(_episode_dir(cfg.out, e))
            if len(xy):
                ax.plot(xy[:, 0], xy[:, 1], color=colour[e["label"]], lw=0.9,
                        label=e["label"])
        ax.set_aspect("equal")
        ax.set_title(f"{shape}, {cfg.laps} laps", fontsize=9)
        ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=6, loc="best")
    fig.tight_layout()
    fig.savefig(out / "tracking_paths.png")
    plt.close(fig)


def _plot_distance(plt: Any, episodes: list[dict[str, Any]], shapes: list[str],
                   labels: list[str], out: Path) -> None:
    """Fig. 6 (b): mean distance from the path, bars per run and shape."""
    fig, ax = plt.subplots(figsize=(1.6 + 1.1 * len(labels), 3.2), dpi=90)
    w = 0.8 / max(1, len(shapes))
    for j, shape in enumerate(shapes):
        vals = [next((e["mean_distance"] for e in episodes
                      if e["shape"] == shape and e["label"] == lab), np.nan) for lab in labels]
        ax.bar(np.arange(len(labels)) + j * w, vals, w, label=shape)
    ax.set_xticks(np.arange(len(labels)) + w * (len(shapes) - 1) / 2)
    ax.set_xticklabels(labels, rotation=20, ha="right", fontsize=7)
    ax.set_ylabel("mean distance from path (m)", fontsize=8)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "tracking_distance.png")
    plt.close(fig)


def _plot_solve_time(plt: Any, episodes: list[dict[str, Any]], labels: list[str],
                     cfg: BenchTrackConfig, out: Path) -> None:
    """Fig. 6 (c): the service's solve time per MPC step, a box per run (log scale)."""
    fig, ax = plt.subplots(figsize=(1.6 + 1.1 * len(labels), 3.2), dpi=90)
    data = []
    for lab in labels:
        ms: list[float] = []
        for e in (e for e in episodes if e["label"] == lab):
            rows = read_csv(_episode_dir(cfg.out, e) / "replans.csv")
            ms += [float(r["solve_ms"]) for r in rows if r["solve_ms"]]
        data.append(ms or [np.nan])
    ax.boxplot(data, showfliers=False)
    ax.set_yscale("log")
    ax.set_xticks(np.arange(1, len(labels) + 1))
    ax.set_xticklabels(labels, rotation=20, ha="right", fontsize=7)
    ax.set_ylabel("MPC solve time per step (ms)", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "tracking_solve_time.png")
    plt.close(fig)


def plot_tracking(episodes: list[dict[str, Any]], cfg: BenchTrackConfig, out: Path) -> None:
    """Fig. 6 (a) paths over the reference, (b) mean distance bars, (c) solve time per step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(dict.fromkeys(e["label"] for e in episodes))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colour = {lab: colours[i % len(colours)] for i, lab in enumerate(labels)}
    shapes = list(dict.fromkeys(e["shape"] for e in episodes))
    _plot_paths(plt, episodes, shapes, colour, cfg, out)
    _plot_distance(plt, episodes, shapes, labels, out)
    _plot_solve_time(plt, episodes, labels, cfg, out)
