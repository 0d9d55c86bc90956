"""The navigation benchmark (paper section VI-D, Table II) over HTTP: ``koopnav-sim bench-nav``.

Protocol (after the paper): for every map, ``pairs`` random start/goal pairs drawn with seeds
``seed0 .. seed0 + pairs - 1`` (:meth:`sim_client.scenarios.Scenario.sample`, so every model
meets exactly the same pairs), one closed-loop episode per (footprint, margin, map, pair, model)
through :func:`sim_client.navigate.navigate`. The paper's maps (``corridor_70``, ``corridor_55``,
``maze_90``) come first, then the harder ones of issue 5 (``corridor_46``, ``corridor_offset``,
``corridor_L``).

Models (Table II's rows plus the structured one), fitted through the service from one collected
dataset (:func:`sim_client.bench.dataset_dir`, reused when the config matches) unless given as
ids (``--model-id KEY=ID``):

* ``integrator``: the data-free baseline;
* ``linear_np`` / ``linear_pa``: phi(x) = x without / with the gait clock (section V-D);
* ``koopman_pa``: the paper's Koopman model, Poly3+Cross+Trig, phase augmented (section V-C);
* ``se2_koopman``: the SE(2)-structured model (docs/models.md), the service's default;
* ``linear_np_w2`` / ``linear_pa_w2`` / ``koopman_pa_w2`` (asked for by name): the paper's
  models fitted on one-step windows (:data:`FIT_OPTIONS`).

A run resumes: fitted model ids are kept in ``OUT/models.json`` and finished episodes (their
``summary.json``, written last) are reused when their settings match; ``--fresh`` re-runs all.

Outputs in ``OUT``: ``table2.json`` (every episode's summary and the aggregates),
``table2.md`` (one Table II per footprint x margin, per map and in total, with collision-free
success and contact ticks), ``paths_<footprint>_m<margin>_<map>.png`` (every episode's pelvis
path over the map), and ``episodes/<...>/`` (each episode's ``summary.json``,
``trajectory.csv``, ``replans.csv``). Nothing here imports ``service``.
"""

from __future__ import annotations

import csv
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim_client.errors import ConfigError

# Key -> (Table II row label, fit body ``model``). The paper's Koopman model is Poly3+Cross+Trig
# with phase augmentation (section VI-A picks it); the structured model uses the same dictionary.
MODELS: dict[str, tuple[str, dict[str, Any]]] = {
    "integrator": ("Integrator", {"kind": "integrator"}),
    "linear_np": ("Linear NP", {"kind": "linear", "phase": False}),
    "linear_pa": ("Linear PA", {"kind": "linear", "phase": True}),
    "koopman_pa": ("Koopman PA", {"kind": "koopman", "phase": True, "poly_degree": 3,
                                  "cross": True, "trig": True}),
    "se2_koopman": ("SE2-Koopman PA", {"kind": "se2_koopman", "phase": True, "poly_degree": 3,
                                       "cross": True, "trig": True}),
}
# The paper's models fitted on one-step windows (``window`` 2: every transition in the frame of
# its own first state) instead of the service's default 16-state windows in the frame of the
# first one. A linear model cannot rotate body velocity by the heading; over a 16-state window
# the heading turns, and the fit averages the rotation away (Linear NP then predicts a fifth of
# the true travel). Fitted on one step from heading 0, which is where every MPC solve starts
# (the robot-local frame), it gets the first step right (docs/navigation.md measures both).
MODELS.update({f"{k}_w2": (f"{MODELS[k][0]} (w=2)", MODELS[k][1])
               for k in ("linear_np", "linear_pa", "koopman_pa")})
#: Table II's rows and the structured model (the ``_w2`` variants are asked for by name)
DEFAULT_MODELS: tuple[str, ...] = ("integrator", "linear_np", "linear_pa", "koopman_pa",
                                   "se2_koopman")
#: extra fields of the ``POST /v1/fits`` body per model key
FIT_OPTIONS: dict[str, dict[str, Any]] = {
    f"{k}_w2": {"window": 2} for k in ("linear_np", "linear_pa", "koopman_pa")}
PAPER_MAPS: tuple[str, ...] = ("corridor_70", "corridor_55", "maze_90")
HARD_MAPS: tuple[str, ...] = ("corridor_46", "corridor_offset", "corridor_L")
# Paper Table II, total row (section VI-D): success rate, mean and max violation (m).
PAPER_TOTAL: dict[str, tuple[float, float | None, float | None]] = {
    "Koopman PA": (0.96, 0.0043, 0.0281),
    "Linear PA": (0.86, None, None),
    "Integrator": (0.60, None, None),
}


@dataclass(frozen=True)
class BenchNavConfig:
    """Settings of one ``koopnav-sim bench-nav`` run."""

    server: str
    out: Path
    models: tuple[str, ...] = DEFAULT_MODELS
    model_ids: dict[str, str] = field(default_factory=dict)
    maps: tuple[str, ...] = PAPER_MAPS + HARD_MAPS
    pairs_corridor: int = 20
    pairs_maze: int = 5
    seed0: int = 0
    footprints: tuple[str, ...] = ("paper", "g1_measured")
    margins: tuple[float, ...] = (0.0,)
    solver: str = "daqp"
    replan_hz: float = 10.0
    logs: Path | None = None
    trajectories: int = 30
    duration_s: float = 60.0
    collect_seed: int = 0
    workers: int = 2
    assets: str | None = None
    progress: bool = True
    command: str | None = None
    #: episodes run at once (processes); the service's solver time is on the same machine
    jobs: int = 1
    #: re-run episodes whose results are already in ``out`` (default: reuse them)
    fresh: bool = False

    def pairs(self, scenario: str) -> int:
        """Pairs per map: the paper's 20 per corridor, 5 per maze (the maze episodes are 5x
        longer)."""
        return self.pairs_maze if scenario.startswith("maze") else self.pairs_corridor


def _log(msg: str) -> None:
    print(f"bench-nav: {msg}", file=sys.stderr, flush=True)


def dataset_for(cfg: Any) -> Path:
    """The logs to fit from: ``cfg.logs``, or a dataset collected into ``cfg.out/dataset``
    (reused when its config matches; :func:`sim_client.bench.dataset_dir`). ``cfg`` is a
    benchmark config with the collection fields (``trajectories``, ``duration_s``, ...)."""
    from sim_client.bench import BenchConfig, dataset_dir

    return dataset_dir(BenchConfig(
        server=cfg.server, out=cfg.out, logs=cfg.logs, trajectories=cfg.trajectories,
        duration_s=cfg.duration_s, seed=cfg.collect_seed, workers=cfg.workers,
        assets=cfg.assets, progress=cfg.progress))


def fit_body(key: str, log_ids: list[str],
             registry: dict[str, tuple[str, dict[str, Any]]] | None = None) -> dict[str, Any]:
    """The ``POST /v1/fits`` body for model ``key``: its spec plus :data:`FIT_OPTIONS`."""
    spec = (MODELS if registry is None else registry)[key][1]
    return {"logs": list(log_ids), "model": dict(spec), **FIT_OPTIONS.get(key, {})}


def fit_models(server: str, keys: tuple[str, ...], logs_dir: Path | None,
               given: dict[str, str] | None = None, progress: bool = True,
               timeout_s: float = 1800.0, cache: Path | None = None,
               registry: dict[str, tuple[str, dict[str, Any]]] | None = None,
               log: Any = None) -> dict[str, str]:
    """Key -> model id: the ``given`` ids, the rest fitted (``POST /v1/fits``) from the logs.

    The logs are uploaded once; each model is one fit job (the service's defaults for window,
    dt = 0.5 s and the validation split, as in the prediction benchmark). ``cache`` (a JSON
    file) remembers what was fitted: a model fitted before with the same spec from the same
    logs directory, and still on the server, is reused, so a resumed benchmark meets the same
    model ids (and its finished episodes stay valid). ``registry``: key -> (label, fit body
    ``model``), default :data:`MODELS`.
    """
    from sim_client.client import ServiceClient, ServiceError, find_logs

    registry = MODELS if registry is None else registry
    log = log or _log
    given = dict(given or {})
    known: dict[str, Any] = {}
    if cache is not None and cache.is_file():
        try:
            known = json.loads(cache.read_text())
        except ValueError:
            known = {}
    todo = [k for k in keys if k not in given]
    if not todo:
        return {k: given[k] for k in keys}
    with ServiceClient(server, timeout=300.0) as client:
        client.health()
        for key in list(todo):
            k = known.get(key) or {}
            if (k.get("spec") == registry[key][1] and k.get("logs") == str(logs_dir)
                    and k.get("options", {}) == FIT_OPTIONS.get(key, {})):
                try:
                    client.model(k["model_id"])
                except ServiceError:
                    continue  # gone from the server: fit again
                given[key] = k["model_id"]
                todo.remove(key)
                log(f"reusing {registry[key][0]}: {given[key]} (from {cache})")
        if todo:
            if logs_dir is None:
                raise ConfigError("bench: models to fit but no dataset")
            files = find_logs(logs_dir)
            log(f"uploading {len(files)} logs")
            log_ids = client.upload_logs(files, progress=progress)
        for key in todo:
            label, spec = registry[key]
            job = client.start_fit(fit_body(key, log_ids, registry))
            done = client.wait(job, timeout=timeout_s, progress=progress)
            given[key] = done["model_id"]
            log(f"fitted {label}: {given[key]}")
            known[key] = {"model_id": given[key], "spec": spec, "logs": str(logs_dir),
                          "options": FIT_OPTIONS.get(key, {})}
            if cache is not None:
                cache.write_text(json.dumps(known, indent=1) + "\n")
    return {k: given[k] for k in keys}


def _episode_dir(cfg: BenchNavConfig, fp: str, margin: float, sc: str, seed: int, key: str
                 ) -> Path:
    return cfg.out / "episodes" / f"{fp}_m{margin:g}" / sc / f"seed{seed}_{key}"


def _with(sc: Any, footprint: str) -> Any:
    """The scenario with ``--footprints`` entry ``footprint`` ("paper": its own)."""
    return sc if footprint == "paper" else sc.with_footprint(footprint)


def _finished(run: Any) -> dict[str, Any] | None:
    """The summary of an episode already run with the same settings, or None.

    A long benchmark killed half way resumes where it stopped: an episode's ``summary.json``
    is written last (after its ``trajectory.csv``), so its presence means the episode is whole.
    """
    f = Path(str(run.out)) / "summary.json"
    try:
        s = json.loads(f.read_text())
    except (OSError, ValueError):
        return None
    same = (s.get("model_id") == run.model_id and s.get("seed") == run.seed
            and s.get("margin") == run.margin and s.get("solver") == run.solver
            and (s.get("config") or {}).get("replan_hz") == run.replan_hz
            and s.get("sample_clearance") == run.sample_clearance
            and (Path(str(run.out)) / "trajectory.csv").exists())
    return s if same else None


def episode_path(out: Path) -> np.ndarray:
    """The pelvis path (x, y) of one episode from its ``trajectory.csv``."""
    with (out / "trajectory.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    return np.array([[float(r["px"]), float(r["py"])] for r in rows]).reshape(-1, 2)


def aggregate(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Table II's cells for a group of episodes: success rate, mean / max violation, plus
    collision-free success, contact ticks, falls and median solve time."""
    n = len(episodes)
    if n == 0:
        return {"n": 0}
    solve = [e["solve_ms_p50"] for e in episodes if e.get("solve_ms_p50") is not None]
    return {
        "n": n,
        "success": sum(e["success"] for e in episodes) / n,
        "collision_free": sum(e["collision_free_success"] for e in episodes) / n,
        # The paper's mean violation: mean over episodes of each episode's mean over ticks.
        "mean_violation": float(np.mean([e["mean_violation"] for e in episodes])),
        "max_violation": float(np.max([e["max_violation"] for e in episodes])),
        "contact_ticks": int(sum(e["contacts"] for e in episodes)),
        "episodes_with_contact": sum(e["contacts"] > 0 for e in episodes),
        "falls": sum(e["fell"] for e in episodes),
        "outcomes": {o: sum(e["outcome"] == o for e in episodes)
                     for o in sorted({e["outcome"] for e in episodes})},
        "solve_ms_p50": float(np.median(solve)) if solve else None,
    }


def tables(episodes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One table per (footprint, margin): rows = models, cells per map and in total."""
    out = []
    groups = sorted({(e["footprint_arg"], e["margin"]) for e in episodes},
                    key=lambda g: (g[0] != "paper", g[0], g[1]))
    for fp, margin in groups:
        eps = [e for e in episodes if e["footprint_arg"] == fp and e["margin"] == margin]
        maps = list(dict.fromkeys(e["scenario"] for e in eps))
        models = list(dict.fromkeys(e["model_key"] for e in eps))
        rows = []
        for key in models:
            mine = [e for e in eps if e["model_key"] == key]
            cells = {m: aggregate([e for e in mine if e["scenario"] == m]) for m in maps}
            paper = [e for e in mine if e["scenario"] in PAPER_MAPS]
            hard = [e for e in mine if e["scenario"] not in PAPER_MAPS]
            rows.append({"model": key, "label": MODELS[key][0] if key in MODELS else key,
                         "maps": cells, "paper_maps": aggregate(paper),
                         "harder_maps": aggregate(hard), "total": aggregate(mine)})
        out.append({"footprint": fp, "margin": margin, "maps": maps, "rows": rows})
    return out


def _cell(a: dict[str, Any]) -> str:
    if not a.get("n"):
        return "-"
    return (f"{100 * a['success']:.0f}% ({100 * a['collision_free']:.0f}%) "
            f"{a['mean_violation']:.4f}/{a['max_violation']:.4f} c{a['contact_ticks']}")


def markdown(report: dict[str, Any]) -> str:
    """Table II per footprint x margin, a legend, and the outcome counts."""
    lines = ["# Navigation benchmark (paper section VI-D, Table II)", ""]
    if report.get("command"):
        lines += ["```", report["command"], "```", ""]
    lines += [
        "Cell: success rate (collision-free success rate) mean/max violation depth (m) "
        "c<contact ticks, 50 Hz, summed over the episodes>. Success = goal reached in the time "
        "limit without a fall; collision-free also needs no MuJoCo robot-wall contact. Pairs "
        f"per map: {report['pairs']}. Models: "
        + ", ".join(f"{MODELS.get(k, (k,))[0]} `{v}`" for k, v in report["model_ids"].items())
        + ".", "",
        "Paper (total, paper footprint): Koopman PA 96 %, mean 0.0043 m, max 0.0281 m; "
        "Linear PA 86 %; Integrator 60 %.", "",
    ]
    for t in report["tables"]:
        lines += [f"## Footprint `{t['footprint']}`, margin {t['margin']:g} m", ""]
        head = ["model", *t["maps"], "paper maps", "harder maps", "total"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in t["rows"]:
            cells = [_cell(r["maps"][m]) for m in t["maps"]]
            cells += [_cell(r["paper_maps"]), _cell(r["harder_maps"]), _cell(r["total"])]
            lines.append("| " + " | ".join([r["label"], *cells]) + " |")
        lines += ["", "Outcomes (total): " + "; ".join(
            f"{r['label']}: " + ", ".join(f"{k} {v}" for k, v in r["total"]["outcomes"].items())
            for r in t["rows"]), ""]
        for m in t["maps"]:
            name = f"paths_{t['footprint']}_m{t['margin']:g}_{m}.png"
            lines.append(f"![{m}]({name})")
        lines.append("")
    lines.append(f"Wall time {report['wall_s']:.0f} s.")
    return "\n".join(lines) + "\n"


def plot_paths(scenario: str, footprint: str, episodes: list[dict[str, Any]], path: Path
               ) -> None:
    """Every episode's pelvis path over the map, one colour per model (solid = success)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    from sim_client.scenarios import box_vertices, load

    sc = load(scenario)
    x0, y0, x1, y1 = sc.bounds
    big = max(y1 - y0, x1 - x0)  # same figure proportions as scenarios.plot
    fig, ax = plt.subplots(figsize=(4.0 * (x1 - x0) / big + 0.8, 4.0 * (y1 - y0) / big + 0.6),
                           dpi=80)
    for ob in sc.obstacles:
        if ob["type"] == "box":
            ax.add_patch(Polygon(box_vertices(ob["center"], ob["size"], ob.get("yaw", 0.0)),
                                 color="0.3"))
        elif ob["type"] == "polygon":
            ax.add_patch(Polygon(np.asarray(ob["vertices"]), color="0.3"))
        elif ob["type"] == "circle":
            ax.add_patch(plt.Circle(ob["center"], ob["radius"], color="0.3"))
        else:
            ax.plot([ob["a"][0], ob["b"][0]], [ob["a"][1], ob["b"][1]], color="0.3", lw=2)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    keys = list(dict.fromkeys(e["model_key"] for e in episodes))
    for e in episodes:
        c = colours[keys.index(e["model_key"]) % len(colours)]
        xy = np.asarray(e["path"])
        if len(xy):
            ax.plot(xy[:, 0], xy[:, 1], color=c, lw=1.0, ls="-" if e["success"] else ":")
            ax.plot(*xy[0], marker="o", color=c, ms=3)
            ax.plot(*e["goal"], marker="*", color=c, ms=6)
    for k in keys:
        ax.plot([], [], color=colours[keys.index(k) % len(colours)],
                label=MODELS.get(k, (k,))[0])
    ax.set_xlim(x0 - 0.1, x1 + 0.1)
    ax.set_ylim(y0 - 0.1, y1 + 0.1)
    ax.set_aspect("equal")
    ax.set_title(f"{scenario}, footprint {footprint} (dotted: failed)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run_bench_nav(cfg: BenchNavConfig) -> dict[str, Any]:
    """Fit (or take) the models, run every episode, write ``table2.{json,md}`` and the PNGs."""
    from sim_client.navigate import NavRun, navigate
    from sim_client.scenarios import half_width, load

    bad = [k for k in cfg.models if k not in MODELS and k not in cfg.model_ids]
    if bad:
        raise ConfigError(f"--models: unknown {bad} (one of {', '.join(MODELS)})")
    for m in cfg.maps:
        load(m)  # fail before any fitting on a bad map name
    cfg.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    need_data = any(k not in cfg.model_ids for k in cfg.models)
    logs_dir = dataset_for(cfg) if need_data else None
    ids = fit_models(cfg.server, cfg.models, logs_dir, cfg.model_ids, cfg.progress,
                     cache=cfg.out / "models.json")
    plan = [(fp, mg, sc, cfg.seed0 + i, key) for fp in cfg.footprints for mg in cfg.margins
            for sc in cfg.maps for i in range(cfg.pairs(sc)) for key in cfg.models]
    # Every footprint meets the same start/goal pairs: drawn clear of the widest one.
    clearance = {m: max(half_width(_with(load(m), fp).footprint) for fp in cfg.footprints)
                 for m in cfg.maps}
    runs = [NavRun(server=cfg.server, model_id=ids[key], scenario=sc, seed=seed,
                   out=_episode_dir(cfg, fp, mg, sc, seed, key), footprint=fp, margin=mg,
                   solver=cfg.solver, replan_hz=cfg.replan_hz, assets=cfg.assets,
                   sample_clearance=clearance[sc]) for fp, mg, sc, seed, key in plan]
    reused = [None if cfg.fresh else _finished(r) for r in runs]
    _log(f"{len(plan)} episodes ({sum(s is not None for s in reused)} already done in "
         f"{cfg.out / 'episodes'}, reused), {cfg.jobs} at a time")
    results: list[dict[str, Any] | None] = list(reused)
    todo = [i for i, s in enumerate(reused) if s is None]

    def done(i: int, s: dict[str, Any], n: int) -> None:
        fp, mg, sc, seed, key = plan[i]
        results[i] = s
        # One line per episode even without progress bars: a long run must show it is alive.
        _log(f"[{n}/{len(todo)}] {fp} m{mg:g} {sc} seed {seed} {key}: {s['outcome']} "
             f"t={s['time_s']:.1f} s viol {s['max_violation']:.3f} contacts {s['contacts']}"
             f" ({time.perf_counter() - t0:.0f} s)")

    if cfg.jobs <= 1:
        for n, i in enumerate(todo, 1):
            done(i, navigate(runs[i]), n)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # spawn: MuJoCo and the policy are built per episode; nothing is forked mid-state
        with ProcessPoolExecutor(cfg.jobs, mp_context=mp.get_context("spawn")) as pool:
            futs = {pool.submit(navigate, runs[i]): i for i in todo}
            for n, f in enumerate(as_completed(futs), 1):
                done(futs[f], f.result(), n)
    episodes: list[dict[str, Any]] = []
    for (fp, _mg, _sc, _seed, key), r, s in zip(plan, runs, results, strict=True):
        assert s is not None
        s = dict(s)
        s.pop("incident_log", None)
        s.pop("config", None)
        s.update({"model_key": key, "footprint_arg": fp,
                  "path": episode_path(Path(str(r.out))).round(3).tolist()})
        episodes.append(s)
    report = {
        "server": cfg.server,
        "command": cfg.command,
        "config": json.loads(json.dumps(asdict(cfg), default=str)),
        "model_ids": ids,
        "pairs": {m: cfg.pairs(m) for m in cfg.maps},
        "tables": tables(episodes),
        "wall_s": time.perf_counter() - t0,
    }
    for fp in cfg.footprints:
        for mg in cfg.margins:
            for sc in cfg.maps:
                eps = [e for e in episodes
                       if e["footprint_arg"] == fp and e["margin"] == mg and e["scenario"] == sc]
                plot_paths(sc, fp, eps, cfg.out / f"paths_{fp}_m{mg:g}_{sc}.png")
    (cfg.out / "table2.json").write_text(json.dumps({**report, "episodes": [
        {k: v for k, v in e.items() if k != "path"} for e in episodes]}, indent=1) + "\n")
    (cfg.out / "table2.md").write_text(markdown(report))
    return report
