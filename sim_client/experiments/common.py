"""What the experiments share: the model catalogue, the dataset, fitting through the service,
and reading an episode's files back. Experiments import this module (and :mod:`.paper`,
:mod:`.plots`, :mod:`.rollouts`), never each other.

Models (Table II's rows plus the structured one), as a key -> (label, fit body ``model``):

* ``integrator``: the data-free baseline;
* ``linear_np`` / ``linear_pa``: phi(x) = x without / with the gait clock (section V-D);
* ``koopman_pa``: the paper's Koopman model, Poly3+Cross+Trig, phase augmented (section V-C);
* ``se2_koopman``: the SE(2)-structured model (docs/models.md), the service's default;
* ``linear_np_w2`` / ``linear_pa_w2`` / ``koopman_pa_w2``: the paper's models fitted on
  one-step windows (:data:`FIT_OPTIONS`).
"""

from __future__ import annotations

import csv
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from sim_client.client import ServiceClient, ServiceError, find_logs
from sim_client.data.collect import CollectConfig, collect
from sim_client.errors import ConfigError

Log = Callable[[str], None]
#: key -> (label, fit body ``model``)
Registry = dict[str, tuple[str, dict[str, Any]]]

# The paper's Koopman model is Poly3+Cross+Trig with phase augmentation (section VI-A picks it);
# the structured model uses the same dictionary.
MODELS: Registry = {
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
#: extra fields of the ``POST /v1/fits`` body per model key
FIT_OPTIONS: dict[str, dict[str, Any]] = {
    f"{k}_w2": {"window": 2} for k in ("linear_np", "linear_pa", "koopman_pa")}


def label(key: str) -> str:
    """The catalogue's label of a model key (the key itself for one not in it)."""
    return MODELS[key][0] if key in MODELS else key


def logger(name: str) -> Log:
    """A progress log on stderr, one line per message prefixed with ``name``."""

    def log(msg: str) -> None:
        print(f"{name}: {msg}", file=sys.stderr, flush=True)

    return log


# --- the dataset --------------------------------------------------------------------------------


class DatasetSettings(Protocol):
    """The collection fields a benchmark config carries (bench-nav, bench-track)."""

    @property
    def out(self) -> Path: ...
    @property
    def logs(self) -> Path | None: ...
    @property
    def trajectories(self) -> int: ...
    @property
    def duration_s(self) -> float: ...
    @property
    def collect_seed(self) -> int: ...
    @property
    def workers(self) -> int: ...
    @property
    def assets(self) -> str | None: ...
    @property
    def progress(self) -> bool: ...


def collected_dataset(out: Path, logs: Path | None, log: Log, *, trajectories: int,
                      duration_s: float, seed: int, workers: int, assets: str | None,
                      progress: bool, strategy: str = "all") -> Path:
    """The logs to fit from: ``logs`` as given, else ``koopnav-sim collect`` into
    ``out/dataset`` (a dataset already there with the same collection config is reused)."""
    if logs is not None:
        return logs
    ccfg = CollectConfig(trajectories=trajectories, duration_s=duration_s, strategy=strategy,
                         seed=seed)
    d = out / "dataset"
    summary = d / "summary.json"
    if summary.is_file():
        try:
            old = json.loads(summary.read_text())["config"]
        except (ValueError, KeyError):
            old = None
        # Compare through JSON so tuples (ranges) and lists compare equal.
        if old == json.loads(json.dumps(ccfg.to_json())):
            log(f"reusing the dataset in {d}")
            return d
    log(f"collecting {trajectories} x {duration_s:g} s into {d}")
    collect(ccfg, d, assets, workers, progress=progress)
    return d


def dataset_for(cfg: DatasetSettings, log: Log) -> Path:
    """:func:`collected_dataset` with a benchmark config's collection fields."""
    return collected_dataset(cfg.out, cfg.logs, log, trajectories=cfg.trajectories,
                             duration_s=cfg.duration_s, seed=cfg.collect_seed,
                             workers=cfg.workers, assets=cfg.assets, progress=cfg.progress)


# --- fitting through the service ----------------------------------------------------------------


def fit_body(key: str, log_ids: list[str], registry: Registry | None = None) -> dict[str, Any]:
    """The ``POST /v1/fits`` body for model ``key``: its spec plus :data:`FIT_OPTIONS`."""
    spec = (MODELS if registry is None else registry)[key][1]
    return {"logs": list(log_ids), "model": dict(spec), **FIT_OPTIONS.get(key, {})}


def _read_cache(cache: Path | None) -> dict[str, Any]:
    if cache is not None and cache.is_file():
        try:
            known: dict[str, Any] = json.loads(cache.read_text())
            return known
        except ValueError:
            pass
    return {}


def _cache_entry(model_id: str, key: str, spec: dict[str, Any], logs_dir: Path | None
                 ) -> dict[str, Any]:
    return {"model_id": model_id, "spec": spec, "logs": str(logs_dir),
            "options": FIT_OPTIONS.get(key, {})}


def _reuse_cached(client: ServiceClient, todo: list[str], known: dict[str, Any],
                  registry: Registry, logs_dir: Path | None, given: dict[str, str],
                  log: Log, cache: Path | None) -> None:
    """Move every key of ``todo`` fitted before the same way (and still on the server) to
    ``given``."""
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


def fit_models(server: str, keys: tuple[str, ...], logs_dir: Path | None, log: Log,
               given: dict[str, str] | None = None, progress: bool = True,
               timeout_s: float = 1800.0, cache: Path | None = None,
               registry: Registry | None = None) -> dict[str, str]:
    """Key -> model id: the ``given`` ids, the rest fitted (``POST /v1/fits``) from the logs.

    The logs are uploaded once; each model is one fit job (the service's defaults for window,
    dt = 0.5 s and the validation split, as in the prediction benchmark). ``cache`` (a JSON
    file) remembers what was fitted: a model fitted before with the same spec from the same
    logs directory, and still on the server, is reused, so a resumed benchmark meets the same
    model ids (and its finished episodes stay valid). ``registry``: key -> (label, fit body
    ``model``), default :data:`MODELS`.
    """
    registry = MODELS if registry is None else registry
    given = dict(given or {})
    known = _read_cache(cache)
    todo = [k for k in keys if k not in given]
    if not todo:
        return {k: given[k] for k in keys}
    with ServiceClient(server, timeout=300.0) as client:
        client.health()
        _reuse_cached(client, todo, known, registry, logs_dir, given, log, cache)
        if todo:
            if logs_dir is None:
                raise ConfigError("bench: models to fit but no dataset")
            files = find_logs(logs_dir)
            log(f"uploading {len(files)} logs")
            log_ids = client.upload_logs(files, progress=progress)
        for key in todo:
            name, spec = registry[key]
            job = client.start_fit(fit_body(key, log_ids, registry))
            done = client.wait(job, timeout=timeout_s, progress=progress)
            given[key] = done["model_id"]
            log(f"fitted {name}: {given[key]}")
            known[key] = _cache_entry(given[key], key, spec, logs_dir)
            if cache is not None:
                cache.write_text(json.dumps(known, indent=1) + "\n")
    return {k: given[k] for k in keys}


# --- an episode's files -------------------------------------------------------------------------


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def episode_path(out: Path) -> np.ndarray:
    """The pelvis path (x, y) of one episode from its ``trajectory.csv``."""
    rows = read_csv(out / "trajectory.csv")
    return np.array([[float(r["px"]), float(r["py"])] for r in rows]).reshape(-1, 2)


def episode_trace(out: Path) -> np.ndarray:
    """The pelvis pose and wall contacts per tick of one episode from its ``trajectory.csv``:
    rows (x, y, yaw, contacts) for the path figures (footprint poses, contact marks)."""
    rows = read_csv(out / "trajectory.csv")
    return np.array([[float(r["px"]), float(r["py"]), float(r["yaw"]),
                      float(r.get("contacts") or 0.0)] for r in rows]).reshape(-1, 4)


def read_summary(out: Path) -> dict[str, Any] | None:
    """An episode's ``summary.json`` (written last: its presence means the episode is
    whole), or None when it is missing or unreadable."""
    try:
        s: dict[str, Any] = json.loads((out / "summary.json").read_text())
        return s
    except (OSError, ValueError):
        return None
