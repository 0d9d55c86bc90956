"""The navigation benchmark (paper section VI-D, Table II) over HTTP: ``koopnav-sim bench-nav``.

Protocol (after the paper): for every map, ``pairs`` random start/goal pairs drawn with seeds
``seed0 .. seed0 + pairs - 1`` (:meth:`sim_client.nav.scenarios.Scenario.sample`, so every model
meets exactly the same pairs), one closed-loop episode per (footprint, margin, map, pair, model)
through :func:`sim_client.nav.navigate.navigate`. The paper's maps (``corridor_70``,
``corridor_55``, ``maze_90``) come first, then the harder ones (``corridor_46``,
``corridor_offset``, ``corridor_L``).

Models: :data:`DEFAULT_MODELS` (Table II's rows plus the structured one) of the catalogue
:data:`sim_client.experiments.common.MODELS` (the ``_w2`` variants are asked for by name),
fitted through the service from one collected dataset
(:func:`sim_client.experiments.common.collected_dataset`, reused when the config matches) unless
given as ids (``--model-id KEY=ID``).

Generated maps (``--family NAME --count N``, issue 13): maps ``family-seed ..
family-seed + N - 1`` of each family (:mod:`sim_client.nav.generate`) are written to
``OUT/maps/<family>/`` and run ``pairs_generated`` episodes each (default one), with the
models of ``--models`` (default for a family run: the service's default kind, ``se2_koopman``).
``family.md`` / ``family.json`` then hold one table per family (episodes, success,
collision-free success, stuck, falls, max violation) with every failure and its cause
(:func:`sim_client.nav.verdict.cause`), beside the paper's Table II totals.

A run resumes: fitted model ids are kept in ``OUT/models.json`` and finished episodes (their
``summary.json``, written last) are reused when their settings match; ``--fresh`` re-runs all.

Outputs in ``OUT``: ``table2.json`` (every episode's summary and the aggregates),
``table2.md`` (one Table II per footprint x margin, per map and in total, with collision-free
success and contact ticks), ``paths_<footprint>_m<margin>_<map>.png`` (every episode's pelvis
path over the map), and ``episodes/<...>/`` (each episode's ``summary.json``,
``trajectory.csv``, ``replans.csv``). Nothing here imports ``service``.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from sim_client.errors import ConfigError
from sim_client.experiments import paper
from sim_client.experiments.common import (
    MODELS,
    dataset_for,
    episode_trace,
    fit_models,
    label,
    logger,
    read_summary,
)
from sim_client.experiments.plots import plot_paths
from sim_client.nav.generate import FAMILIES, write_family
from sim_client.nav.loop import DEFAULT_MAX_ESCAPES, ON_RELAXED
from sim_client.nav.navigate import NavRun, navigate
from sim_client.nav.scenarios import Scenario, half_width, load
from sim_client.nav.verdict import cause, verdict
from sim_client.procs import die_with_parent

#: Table II's rows and the structured model (the ``_w2`` variants are asked for by name)
DEFAULT_MODELS: tuple[str, ...] = ("integrator", "linear_np", "linear_pa", "koopman_pa",
                                   "se2_koopman")
PAPER_MAPS: tuple[str, ...] = ("corridor_70", "corridor_55", "maze_90")
HARD_MAPS: tuple[str, ...] = ("corridor_46", "corridor_offset", "corridor_L")
#: a family run's default model: the service's default kind
FAMILY_MODELS: tuple[str, ...] = ("se2_koopman",)
#: path figures per family: its first maps (plus every map with a failure)
FAMILY_PLOTS = 3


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
    #: MPC sub-knots per segment; None: the service's default
    substeps: int | None = None
    #: NavConfig's (None: the service's default heading weight)
    weight_yaw: float | None = None
    slow_distance: float | None = None
    on_relaxed: str = ON_RELAXED[0]
    max_escapes: int = DEFAULT_MAX_ESCAPES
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
    #: write each episode's recording (``episode.mcap`` in its folder, for Foxglove)
    record: bool = False
    #: generated map families to run (:data:`sim_client.nav.generate.FAMILIES`)
    families: tuple[str, ...] = ()
    #: maps per family, and the seed of the first
    count: int = 100
    family_seed: int = 0
    #: start/goal pairs per generated map
    pairs_generated: int = 1
    #: the generated maps' files (filled in by :func:`run_bench_nav`)
    generated: tuple[str, ...] = ()

    def pair_seeds(self, scenario: str) -> list[int]:
        """The start/goal draw seeds of a map: ``seed0 ..`` for a built-in map (every map the
        same seeds), ``seed0 + map seed x pairs_generated ..`` for a generated one, so that each
        generated map meets its own start poses (a family run would otherwise start every map
        from the same place and heading) while every model still meets the same ones."""
        n = self.pairs(scenario)
        if scenario in self.generated:
            map_seed = self.family_seed + self.generated.index(scenario) % max(self.count, 1)
            return [self.seed0 + map_seed * n + i for i in range(n)]
        return [self.seed0 + i for i in range(n)]

    def pairs(self, scenario: str) -> int:
        """Pairs per map: the paper's 20 per corridor, 5 per maze (the maze episodes are 5x
        longer), ``pairs_generated`` per generated map."""
        if scenario in self.generated:
            return self.pairs_generated
        return self.pairs_maze if map_name(scenario).startswith("maze") else self.pairs_corridor


def map_name(scenario: str) -> str:
    """A map's name for folders and figures: a file's stem (``maps/lz/lz_0003.json`` ->
    ``lz_0003``), a built-in's name."""
    return Path(scenario).stem if scenario.endswith(".json") else scenario


_log = logger("bench-nav")


def _episode_dir(cfg: BenchNavConfig, fp: str, margin: float, sc: str, seed: int, key: str
                 ) -> Path:
    return cfg.out / "episodes" / f"{fp}_m{margin:g}" / map_name(sc) / f"seed{seed}_{key}"


def _with(sc: Scenario, footprint: str) -> Scenario:
    """The scenario with ``--footprints`` entry ``footprint`` ("paper": its own)."""
    return sc if footprint == "paper" else sc.with_footprint(footprint)


def _finished(run: NavRun) -> dict[str, Any] | None:
    """The summary of an episode already run with the same settings, or None.

    A long benchmark killed half way resumes where it stopped: an episode's ``summary.json``
    is written last (after its ``trajectory.csv``), so its presence means the episode is whole.
    """
    out = Path(str(run.out))
    s = read_summary(out)
    if s is None:
        return None
    conf = s.get("config") or {}
    same = (s.get("model_id") == run.model_id and s.get("seed") == run.seed
            and s.get("margin") == run.margin and s.get("solver") == run.solver
            and conf.get("replan_hz") == run.replan_hz
            and conf.get("substeps") == run.substeps
            and conf.get("weight_yaw") == run.weight_yaw
            and conf.get("slow_distance") == run.slow_distance
            # episodes from before these settings existed ran as "stand" and without escapes
            and conf.get("on_relaxed", "stand") == run.on_relaxed
            and conf.get("max_escapes", 0) == run.max_escapes
            and s.get("sample_clearance") == run.sample_clearance
            and (out / "trajectory.csv").exists()
            # a generated map file rewritten since (another generator version) is run again
            and not (run.scenario.endswith(".json") and Path(run.scenario).stat().st_mtime
                     > (out / "summary.json").stat().st_mtime))
    return s if same else None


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
        "stuck": sum(e["outcome"] == "stuck" for e in episodes),
        "outcomes": {o: sum(e["outcome"] == o for e in episodes)
                     for o in sorted({e["outcome"] for e in episodes})},
        "solve_ms_p50": float(np.median(solve)) if solve else None,
    }


def tables(episodes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One table per (footprint, margin): rows = models, cells per map and in total."""
    out = []
    episodes = [e for e in episodes if not e.get("family")]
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
            rows.append({"model": key, "label": label(key),
                         "maps": cells, "paper_maps": aggregate(paper),
                         "harder_maps": aggregate(hard), "total": aggregate(mine)})
        out.append({"footprint": fp, "margin": margin, "maps": maps, "rows": rows})
    return out


def family_tables(episodes: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (family, footprint, margin, model) of the generated maps' episodes:
    :func:`aggregate`'s cells plus every failure (map, seed, cause)."""
    gen = [e for e in episodes if e.get("family")]
    keys = list(dict.fromkeys((e["family"], e["footprint_arg"], e["margin"], e["model_key"])
                              for e in gen))
    out = []
    for fam, fp, mg, key in keys:
        eps = [e for e in gen if (e["family"], e["footprint_arg"], e["margin"],
                                  e["model_key"]) == (fam, fp, mg, key)]
        failures = [{"map": e["scenario"], "seed": e["seed"], "cause": c,
                     "footprint": e.get("footprint"), "max_violation": e["max_violation"]}
                    for e in eps if (c := e.get("cause")) is not None]
        maps = sorted({e["scenario"] for e in eps})
        # the footprint by its name ("paper" means each generated map's own, g1_measured)
        name = ",".join(sorted({str(e.get("footprint") or fp) for e in eps}))
        out.append({"family": fam, "footprint": name, "footprint_arg": fp, "margin": mg,
                    "model": key,
                    "label": label(key), "maps": len(maps), **aggregate(eps),
                    "failures": failures})
    return out


def family_markdown(report: dict[str, Any]) -> str:
    """The generated maps' table per family, the failures with their causes, Table II's
    totals beside it."""
    lines = ["# Navigation on generated maps (sim_client.nav.generate)", ""]
    if report.get("command"):
        lines += ["```", report["command"], "```", ""]
    lines += [
        "One row per family x footprint x margin x model. Success = goal reached in the time "
        "limit without a fall; collision-free also needs no MuJoCo robot-wall contact tick; "
        "stuck = moved < 0.1 m in 5 s; max violation = deepest footprint penetration (m). "
        "Models: " + ", ".join(f"{label(k)} `{v}`" for k, v in report["model_ids"].items())
        + ".", "",
        "| family | footprint | margin (m) | model | maps | episodes | success | "
        "collision-free | stuck | falls | max violation (m) | contact ticks |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in report["families"]:
        lines.append(
            f"| {r['family']} | {r['footprint']} | {r['margin']:g} | {r['label']} | "
            f"{r['maps']} | {r['n']} | {100 * r['success']:.1f} % | "
            f"{100 * r['collision_free']:.1f} % | {r['stuck']} | {r['falls']} | "
            f"{r['max_violation']:.4f} | {r['contact_ticks']} |")
    lines += ["", "Paper, Table II (total over its maps, its footprints, no G1 arms): " + "; ".join(
        f"{name} {100 * ok:.0f} %" + (f", mean {mean:.4f} m, max {mx:.4f} m"
                                      if mean is not None and mx is not None else "")
        for name, (ok, mean, mx) in paper.TABLE_II_TOTAL.items()) + ".", "", "## Failures", ""]
    any_fail = False
    for r in report["families"]:
        for f in r["failures"]:
            any_fail = True
            lines.append(f"- {r['family']} {f['map']} seed {f['seed']} ({r['footprint']}, "
                         f"margin {r['margin']:g}, {r['label']}): {f['cause']} (max violation "
                         f"{f['max_violation']:.4f} m)")
    if not any_fail:
        lines.append("None.")
    lines += [""] + [f"![{n}]({n}.png)" for n in report.get("family_pngs", [])]
    lines += ["", f"Wall time {report['wall_s']:.0f} s."]
    return "\n".join(lines) + "\n"


def _cell(a: dict[str, Any]) -> str:
    if not a.get("n"):
        return "-"
    stuck = f" stuck {a['stuck']}" if a.get("stuck") else ""
    return (f"{100 * a['success']:.0f}% ({100 * a['collision_free']:.0f}%) "
            f"{a['mean_violation']:.4f}/{a['max_violation']:.4f} c{a['contact_ticks']}{stuck}")


def markdown(report: dict[str, Any]) -> str:
    """Table II per footprint x margin, a legend, and the outcome counts."""
    lines = ["# Navigation benchmark (paper section VI-D, Table II)", ""]
    if report.get("command"):
        lines += ["```", report["command"], "```", ""]
    lines += [
        "Cell: success rate (collision-free success rate) mean/max violation depth (m) "
        "c<contact ticks, 50 Hz, summed over the episodes> [stuck <episodes that ended stuck>]. "
        "Success = goal reached in the time "
        "limit without a fall; collision-free also needs no MuJoCo robot-wall contact. Pairs "
        f"per map: {report['pairs']}. Models: "
        + ", ".join(f"{label(k)} `{v}`" for k, v in report["model_ids"].items())
        + ".", "",
        "Paper (total, paper footprint): " + "; ".join(
            f"{name} {100 * ok:.0f} %" + (f", mean {mean:.4f} m, max {mx:.4f} m"
                                          if mean is not None and mx is not None else "")
            for name, (ok, mean, mx) in paper.TABLE_II_TOTAL.items()) + ".", "",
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
    if report.get("families"):
        lines += ["Generated maps: see [family.md](family.md).", ""]
    lines.append(f"Wall time {report['wall_s']:.0f} s.")
    return "\n".join(lines) + "\n"


def _plan(cfg: BenchNavConfig, ids: dict[str, str]
          ) -> tuple[list[tuple[str, float, str, int, str]], list[NavRun]]:
    """Every episode as (footprint, margin, map, seed, model key), and its :class:`NavRun`."""
    plan = [(fp, mg, sc, seed, key) for fp in cfg.footprints for mg in cfg.margins
            for sc in cfg.maps for seed in cfg.pair_seeds(sc) for key in cfg.models]
    # Every footprint meets the same start/goal pairs: drawn clear of the widest one.
    clearance = {m: max(half_width(_with(load(m), fp).footprint) for fp in cfg.footprints)
                 for m in cfg.maps}
    runs = [NavRun(server=cfg.server, model_id=ids[key], scenario=sc, seed=seed,
                   out=_episode_dir(cfg, fp, mg, sc, seed, key), footprint=fp, margin=mg,
                   record=(_episode_dir(cfg, fp, mg, sc, seed, key) / "episode.mcap"
                           if cfg.record else None),
                   solver=cfg.solver, substeps=cfg.substeps, replan_hz=cfg.replan_hz,
                   weight_yaw=cfg.weight_yaw, slow_distance=cfg.slow_distance,
                   on_relaxed=cfg.on_relaxed,
                   max_escapes=cfg.max_escapes,
                   assets=cfg.assets,
                   sample_clearance=clearance[sc]) for fp, mg, sc, seed, key in plan]
    return plan, runs


def _run_episodes(cfg: BenchNavConfig, plan: list[tuple[str, float, str, int, str]],
                  runs: list[NavRun], t0: float) -> list[dict[str, Any]]:
    """Each episode's summary: reused from ``cfg.out`` (unless ``fresh``) or run, ``cfg.jobs``
    at a time."""
    reused = [None if cfg.fresh else _finished(r) for r in runs]
    _log(f"{len(plan)} episodes ({sum(s is not None for s in reused)} already done in "
         f"{cfg.out / 'episodes'}, reused), {cfg.jobs} at a time")
    results: list[dict[str, Any] | None] = list(reused)
    todo = [i for i, s in enumerate(reused) if s is None]

    def done(i: int, s: dict[str, Any], n: int) -> None:
        fp, mg, sc, seed, key = plan[i]
        results[i] = s
        # One line per episode even without progress bars: a long run must show it is alive.
        _log(f"[{n}/{len(todo)}] {fp} m{mg:g} {map_name(sc)} seed {seed} {key}: "
             f"{verdict(s)} t={s['time_s']:.1f} s viol {s['max_violation']:.3f}"
             f" ({time.perf_counter() - t0:.0f} s)")

    if cfg.jobs <= 1:
        for n, i in enumerate(todo, 1):
            done(i, navigate(runs[i]), n)
    else:
        # spawn: MuJoCo and the policy are built per episode; nothing is forked mid-state
        with ProcessPoolExecutor(cfg.jobs, mp_context=mp.get_context("spawn"),
                                 initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
            futs = {pool.submit(navigate, runs[i]): i for i in todo}
            for n, f in enumerate(as_completed(futs), 1):
                done(futs[f], f.result(), n)
    out = []
    for s in results:
        assert s is not None
        out.append(s)
    return out


def _table_rows(cfg: BenchNavConfig, plan: list[tuple[str, float, str, int, str]],
                runs: list[NavRun], results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The episodes as Table II aggregates them: summary + model key, footprint, verdict,
    cause, family (generated maps), path."""
    family = {p: Path(p).parent.name for p in cfg.generated}
    episodes: list[dict[str, Any]] = []
    for (fp, _mg, sc, _seed, key), r, s in zip(plan, runs, results, strict=True):
        s = dict(s)
        v, c = verdict(s), cause(s)
        s.pop("incident_log", None)
        s.pop("config", None)
        s.update({"model_key": key, "footprint_arg": fp, "verdict": v, "cause": c,
                  "family": family.get(sc), "map_file": sc,
                  "trace": episode_trace(Path(str(r.out))).round(3).tolist()})
        s["path"] = [row[:2] for row in s["trace"]]
        episodes.append(s)
    return episodes


def _write(cfg: BenchNavConfig, report: dict[str, Any], episodes: list[dict[str, Any]]
           ) -> None:
    """The path figures, ``table2.json`` and ``table2.md`` (and ``family.{json,md}`` for
    generated maps: their figures for the first :data:`FAMILY_PLOTS` maps of each family and
    every map with a failure)."""
    pngs = []
    for fp in cfg.footprints:
        for mg in cfg.margins:
            for sc in cfg.maps:
                eps = [e for e in episodes
                       if e["footprint_arg"] == fp and e["margin"] == mg and e["map_file"] == sc]
                if sc in cfg.generated:
                    k = cfg.generated.index(sc) % max(cfg.count, 1)
                    if k >= FAMILY_PLOTS and all(e["cause"] is None for e in eps):
                        continue
                    pngs.append(f"paths_{fp}_m{mg:g}_{map_name(sc)}")
                plot_paths(sc, fp, eps, cfg.out / f"paths_{fp}_m{mg:g}_{map_name(sc)}.png")
    slim = [{k: v for k, v in e.items() if k not in ("path", "trace")} for e in episodes]
    (cfg.out / "table2.json").write_text(json.dumps({**report, "episodes": slim}, indent=1)
                                         + "\n")
    (cfg.out / "table2.md").write_text(markdown(report))
    if cfg.generated:
        report = {**report, "family_pngs": pngs}
        (cfg.out / "family.json").write_text(json.dumps(
            {**report, "episodes": [e for e in slim if e["family"]]}, indent=1) + "\n")
        (cfg.out / "family.md").write_text(family_markdown(report))


def run_bench_nav(cfg: BenchNavConfig) -> dict[str, Any]:
    """Fit (or take) the models, run every episode, write ``table2.{json,md}`` and the PNGs."""
    bad = [k for k in cfg.models if k not in MODELS and k not in cfg.model_ids]
    if bad:
        raise ConfigError(f"--models: unknown {bad} (one of {', '.join(MODELS)})")
    bad_fam = [f for f in cfg.families if f not in FAMILIES]
    if bad_fam:
        raise ConfigError(f"--family: unknown {bad_fam} (one of {', '.join(FAMILIES)})")
    for m in cfg.maps:
        load(m)  # fail before any fitting on a bad map name
    cfg.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if cfg.families:
        files = tuple(str(p) for f in cfg.families
                      for p in write_family(f, cfg.count, cfg.out / "maps" / f, cfg.family_seed))
        _log(f"{len(files)} generated maps in {cfg.out / 'maps'} "
             f"({time.perf_counter() - t0:.0f} s)")
        cfg = replace(cfg, maps=cfg.maps + files, generated=files)
    need_data = any(k not in cfg.model_ids for k in cfg.models)
    logs_dir = dataset_for(cfg, _log) if need_data else None
    ids = fit_models(cfg.server, cfg.models, logs_dir, _log, cfg.model_ids, cfg.progress,
                     cache=cfg.out / "models.json")
    plan, runs = _plan(cfg, ids)
    episodes = _table_rows(cfg, plan, runs, _run_episodes(cfg, plan, runs, t0))
    report = {
        "server": cfg.server,
        "command": cfg.command,
        "config": json.loads(json.dumps(asdict(cfg), default=str)),
        "model_ids": ids,
        "pairs": {m: cfg.pairs(m) for m in cfg.maps},
        "tables": tables(episodes),
        "families": family_tables(episodes),
        "wall_s": time.perf_counter() - t0,
    }
    _write(cfg, report, episodes)
    return report
