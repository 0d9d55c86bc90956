"""The prediction benchmark (paper section VI-A/VI-B: Table I, Fig. 4, Fig. 5) over HTTP.

``koopnav-sim bench-predict`` = :func:`run_bench`:

1. Dataset: ``--logs DIR`` is reused as is; otherwise ``koopnav-sim collect`` runs into
   ``OUT/dataset`` (a dataset already there with the same collection config is reused).
2. Every log is uploaded (``POST /v1/logs``) and one sweep started (``POST /v1/sweeps``): the
   service splits by trajectory and fits the whole Table I grid plus the SE(2) model; the MLP's
   training-sample cap (and, for smoke tests, its epochs) go in the sweep's base ``model`` spec.
3. The job's leaderboard gives the one-step table; ``GET /v1/models/{id}`` gives each model's
   12-step rollout curves (mean and std over held-out windows).
4. A held-out constant-command trajectory is simulated here (fresh seed, not a dataset seed) and
   every plotted model is rolled out from its start state through ``POST /v1/models/{id}/predict``.
5. :mod:`sim_client.experiments.predict_report` writes ``report.json``, ``report.md`` and the PNGs.

Nothing here imports ``service``: the service is only reached through :mod:`sim_client.client`.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from sim_client.client import ServiceClient, find_logs
from sim_client.errors import ConfigError
from sim_client.experiments.common import collected_dataset, logger
from sim_client.experiments.predict_report import STRUCTURED, write_report
from sim_client.experiments.rollouts import ConstantCommand, constant_rollouts, simulate_constant

# The models of the paper's Fig. 4 / Fig. 5 plus the structured model, in plotting order.
PLOTTED: tuple[str, ...] = (
    "Koopman-PA (Poly3+Cross+Trig)",
    "Linear-PA",
    "MLP-PA",
    "Integrator",
    "SE2-Koopman-PA (Poly3+Cross+Trig)",
)


@dataclass(frozen=True)
class BenchConfig:
    """Settings of one benchmark run (see :func:`run_bench`)."""

    server: str
    out: Path
    logs: Path | None = None
    trajectories: int = 150
    duration_s: float = 150.0
    seed: int = 0
    workers: int = 2
    strategy: str = "all"
    mlp_samples: int = 50_000
    mlp_epochs: int | None = None
    dt: float = 0.5
    window: int = 16
    window_stride: int = 1
    validation_fraction: float = 0.2
    split_seed: int = 0
    job: str | None = None
    timeout_s: float = 7200.0
    assets: str | None = None
    constant: ConstantCommand = field(default_factory=ConstantCommand)
    progress: bool = True
    command: str | None = None  # the command line, recorded in the report

    def sweep_body(self, log_ids: list[str]) -> dict[str, Any]:
        """The ``POST /v1/sweeps`` body: dataset settings and the grid's base model spec."""
        model: dict[str, Any] = {"max_train_samples": self.mlp_samples}
        if self.mlp_epochs is not None:
            model["epochs"] = self.mlp_epochs
        return {
            "logs": log_ids,
            "model": model,
            "dt": self.dt,
            "window": self.window,
            "window_stride": self.window_stride,
            "validation_fraction": self.validation_fraction,
            "seed": self.split_seed,
        }


_log = logger("bench-predict")


def dataset_dir(cfg: BenchConfig) -> Path:
    """The logs to benchmark on: ``cfg.logs``, else collected (or reused) in ``OUT/dataset``."""
    return collected_dataset(cfg.out, cfg.logs, _log, trajectories=cfg.trajectories,
                             duration_s=cfg.duration_s, seed=cfg.seed, workers=cfg.workers,
                             assets=cfg.assets, progress=cfg.progress, strategy=cfg.strategy)


def _pick_models(board: list[dict[str, Any]]) -> dict[str, str]:
    """Label -> model id of the plotted models present (NP stand-ins when logs lack phase)."""
    by_label = {r["model"]: r["model_id"] for r in board if r.get("model_id")}
    out = {}
    for label in PLOTTED:
        alt = label.replace("-PA", "-NP")
        if label in by_label:
            out[label] = by_label[label]
        elif alt in by_label:
            out[alt] = by_label[alt]
    return out


def _sweep(client: ServiceClient, cfg: BenchConfig, files: list[Path]
           ) -> tuple[str, dict[str, Any]]:
    """Upload the logs and run one sweep (or take ``cfg.job``); its id and the finished job."""
    if cfg.job is None:
        _log(f"uploading {len(files)} logs to {cfg.server}")
        log_ids = client.upload_logs(files, progress=cfg.progress)
        job_id = client.start_sweep(cfg.sweep_body(log_ids))
        _log(f"sweep {job_id} started")
    else:
        job_id = cfg.job
        _log(f"reusing sweep {job_id}")
    job = client.wait(job_id, timeout=cfg.timeout_s, progress=cfg.progress)
    if job.get("kind") != "sweep" or not job.get("leaderboard"):
        raise ConfigError(f"job {job_id} is not a finished sweep")
    return job_id, job


def _curves(client: ServiceClient, board: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per leaderboard row, its 12-step rollout curves and fit facts (``GET /v1/models/{id}``)."""
    _log(f"fetching {len(board)} models")
    curves: dict[str, dict[str, Any]] = {}
    for row in board:
        m = client.model(row["model_id"])
        met = m.get("metrics") or {}
        curves[row["model"]] = {
            "model_id": row["model_id"],
            "rollout_rmse_pos": met.get("rollout_rmse_pos"),
            "rollout_rmse_pos_std": met.get("rollout_rmse_pos_std"),
            "rollout_rmse_phys": met.get("rollout_rmse_phys"),
            "rollout_rmse_phys_std": met.get("rollout_rmse_phys_std"),
            "rollout_windows": met.get("rollout_windows"),
            "clipping": _clip_summary(m.get("clipping")),
            "transitions": m.get("transitions"),
            "dataset": m.get("dataset"),
        }
    return curves


def run_bench(cfg: BenchConfig) -> dict[str, Any]:
    """Run the whole benchmark; write ``report.json``/``report.md``/PNGs into ``cfg.out``."""
    if cfg.mlp_samples < 1:
        raise ConfigError("--mlp-samples must be >= 1")
    cfg.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with ServiceClient(cfg.server, timeout=300.0) as client:
        client.health()  # fail early and clearly when the server is not there
        logs_dir = dataset_dir(cfg)
        files = find_logs(logs_dir)
        job_id, job = _sweep(client, cfg, files)
        board: list[dict[str, Any]] = job["leaderboard"]
        body = job.get("request") or {}
        curves = _curves(client, board)
        dt = float(body.get("dt") or cfg.dt)
        _log("simulating the held-out constant-command trajectory")
        truth = simulate_constant(cfg.constant, cfg.assets)
        picked = _pick_models(board)
        const = constant_rollouts(client, truth, cfg.constant, picked, dt)
    report = {
        "server": cfg.server,
        "config": _jsonable(asdict(cfg)),
        "dataset": {"dir": str(logs_dir), "logs": len(files),
                    "collection": _read_summary(logs_dir)},
        "sweep": {"job_id": job_id, "request": {k: v for k, v in body.items() if k != "logs"},
                  "created_at": job.get("created_at"), "updated_at": job.get("updated_at")},
        "leaderboard": board,
        "curves": curves,
        "plotted": list(picked),
        "structured": STRUCTURED if STRUCTURED in curves else None,
        "constant_command": {"command": asdict(cfg.constant), "truth": truth, **const},
        "wall_s": time.perf_counter() - t0,
    }
    report["bar"] = write_report(report, cfg.out)
    return report


def _clip_summary(clip: dict[str, Any] | None) -> dict[str, Any] | None:
    """The spectral-clipping facts the report cites (how many eigenvalues moved, radius)."""
    if not clip:
        return None
    keys = ("route", "clipped", "spectral_radius_before", "spectral_radius_after",
            "frobenius_change")
    return {k: clip[k] for k in keys if k in clip} or None


def _read_summary(logs_dir: Path) -> dict[str, Any] | None:
    p = logs_dir / "summary.json"
    if not p.is_file():
        return None
    try:
        s = json.loads(p.read_text())
    except ValueError:
        return None
    keys = ("trajectories", "logs_written", "falls", "logged_s", "wall_s", "real_time_factor",
            "config")
    return {k: s.get(k) for k in keys}


def _jsonable(v: Any) -> Any:
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v
