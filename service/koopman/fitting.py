"""The fitting workflows the service runs: one model, or the whole Table I sweep.

Every lifted-linear model (Koopman, Linear, Component-wise Linear) and every SE(2) model is a
closed-form regression on sums of outer products (paper eq. 1). All of them are sub-blocks of
the sums of the largest dictionary (Poly3 + Cross + Trig on the phase-augmented state): the
smaller dictionaries' features are a subset of its features, and the NP state is a subset of
the PA state. So a sweep makes one streaming pass over the data for each family and then solves
every grid point from the same sums.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from itertools import product
from typing import Any

import numpy as np

from service.errors import DatasetError, InvalidInput
from service.koopman.dataset import WindowSet, build_windows, split_by_trajectory
from service.koopman.edmd import GramAccumulator
from service.koopman.frames import to_world
from service.koopman.metrics import evaluate, rollout_score
from service.koopman.models import DynamicsModel, IntegratorModel, model_from_arrays
from service.koopman.models.lifted import (
    COMMAND_NAMES,
    STATE_NAMES,
    KoopmanModel,
    LinearModel,
    accumulate_lifted,
    finish_linear,
    lifting_for,
    solve_component_linear,
)
from service.koopman.models.mlp import train_mlp
from service.koopman.models.se2 import (
    DISPLACEMENT_NAMES,
    HEADING_FREE_NAMES,
    accumulate_se2,
    finish_se2,
    se2_lifting,
)
from service.koopman.observables import Lifting, paper_lifting, subset_indices
from service.koopman.spec import DatasetSpec, ModelSpec
from service.koopman.trajectory import Trajectory

__all__ = [
    "FitResult",
    "leaderboard",
    "model_from_arrays",
    "predict_world",
    "run_fit",
    "run_sweep",
]

Progress = Callable[[float, str], None]


def _noop(fraction: float, message: str) -> None:
    return None


@dataclass
class FitResult:
    model: DynamicsModel
    spec: ModelSpec
    label: str
    metrics: dict[str, Any]
    transitions: dict[str, int]
    fit_seconds: float
    lift_dim: int | None
    dataset: dict[str, Any]

    def info(self) -> dict[str, Any]:
        return self.model.info()


class NamedSums:
    """EDMD sums over a dictionary, solvable for any named subset of features and targets."""

    def __init__(self, acc: GramAccumulator, features: list[str], targets: list[str]) -> None:
        self.acc = acc
        self.features = features
        self.targets = targets

    def rms(self, features: Sequence[str]) -> np.ndarray:
        """Root mean square of each named feature over the data (sqrt of diag Y)."""
        idx = subset_indices(self.features, features)
        return np.sqrt(np.diag(self.acc.G)[idx] / max(self.acc.count, 1))

    def solve(self, features: Sequence[str], targets: Sequence[str], ridge: float) -> np.ndarray:
        return self.acc.solve(
            ridge=ridge,
            features=subset_indices(self.features, features),
            targets=subset_indices(self.targets, targets),
        )


def lifted_sums(lifting: Lifting, n: int, ws: WindowSet, progress: Progress) -> NamedSums:
    names = lifting.feature_names(STATE_NAMES[:n])
    acc = accumulate_lifted(lifting, n, _progress_chunks(ws, progress))
    return NamedSums(acc, [*names, *COMMAND_NAMES], names)


def se2_sums(lifting: Lifting, h_dim: int, ws: WindowSet, progress: Progress) -> NamedSums:
    names = lifting.feature_names(HEADING_FREE_NAMES[:h_dim])
    acc = accumulate_se2(lifting, h_dim, _progress_chunks(ws, progress))
    return NamedSums(acc, [*names, *COMMAND_NAMES], [*names, *DISPLACEMENT_NAMES])


def _progress_chunks(ws: WindowSet, progress: Progress, chunk: int = 512) -> Any:
    total = max(ws.n_windows, 1)
    done = 0
    for x, u in ws.iter_chunks(chunk):
        yield x, u
        done += x.shape[0]
        progress(done / total, f"accumulating {done}/{total} windows")


def solve_from_sums(
    spec: ModelSpec, dt: float, sums: NamedSums, train: WindowSet | None = None
) -> DynamicsModel:
    """Closed-form fit of a lifted-linear or SE(2) model from (possibly larger) sums.

    With ``train``, spectral clipping picks its route by the rollout error on a sample of the
    training windows (``metrics.rollout_score``), never by the validation data.
    """
    n = 8 if spec.uses_phase else 6
    score = None if train is None else (lambda m: rollout_score(m, train))
    if spec.kind == "component_linear":
        return solve_component_linear(
            lambda f, t: sums.solve(f, t, spec.ridge), spec, dt
        )
    if spec.kind in ("koopman", "linear"):
        names = lifting_for(spec).feature_names(STATE_NAMES[:n])
        K = sums.solve([*names, *COMMAND_NAMES], names, spec.ridge)
        cls = KoopmanModel if spec.kind == "koopman" else LinearModel
        return finish_linear(cls, spec, dt, K, len(names), scale=sums.rms(names), score=score)
    if spec.kind == "se2_koopman":
        h = 5 if spec.uses_phase else 3
        names = se2_lifting(spec).feature_names(HEADING_FREE_NAMES[:h])
        feats = [*names, *COMMAND_NAMES]
        K_z = sums.solve(feats, names, spec.ridge)
        K_d = sums.solve(feats, list(DISPLACEMENT_NAMES), spec.ridge)
        return finish_se2(spec, dt, K_z, K_d, scale=sums.rms(names), score=score)
    raise InvalidInput(f"{spec.kind} is not a closed-form model", field="model.kind")


def _mlp_fit(
    spec: ModelSpec, ws: WindowSet, seed: int, progress: Progress
) -> DynamicsModel:
    n = 8 if spec.uses_phase else 6
    total = ws.transitions
    keep = min(1.0, spec.max_train_samples / max(total, 1))
    rng = np.random.default_rng(seed)
    xs, us, ys = [], [], []
    for x, u in ws.iter_chunks(2048):
        x0 = x[:, :-1, :n].reshape(-1, n)
        x1 = x[:, 1:, :n].reshape(-1, n)
        uu = u.reshape(-1, 3)
        m = rng.random(x0.shape[0]) < keep if keep < 1.0 else slice(None)
        xs.append(x0[m])
        us.append(uu[m])
        ys.append(x1[m])
    return train_mlp(
        spec, ws.dt, np.concatenate(xs), np.concatenate(us), np.concatenate(ys),
        seed=seed, progress=progress,
    )


def _split(
    trajs: Sequence[Trajectory], dataset: DatasetSpec, phase: bool
) -> tuple[WindowSet, WindowSet, bool, dict[str, Any]]:
    if not trajs:
        raise DatasetError("no logs given", field="logs")
    train_idx, val_idx = split_by_trajectory(len(trajs), dataset.validation_fraction,
                                             dataset.seed)
    train = build_windows([trajs[i] for i in train_idx], dataset, phase, train_idx)
    if val_idx:
        try:
            val = build_windows([trajs[i] for i in val_idx], dataset, phase, val_idx)
        except DatasetError as exc:
            raise DatasetError(
                f"the validation logs {val_idx} are too short for one window: {exc.message}",
                field="validation_fraction",
            ) from exc
        held_out = True
    else:
        val, held_out = train, False
    info = {
        **dataset.to_dict(),
        "train_logs": train_idx,
        "validation_logs": val_idx,
        "phase_available": all(t.phase is not None for t in trajs),
    }
    return train, val, held_out, info


def _result(
    model: DynamicsModel, spec: ModelSpec, val: WindowSet, held_out: bool, train: WindowSet,
    dataset: DatasetSpec, info: dict[str, Any], seconds: float,
) -> FitResult:
    metrics = evaluate(model, val, dataset.rollout_horizon, seed=dataset.seed)
    metrics["split"] = "validation" if held_out else "train"
    return FitResult(
        model=model,
        spec=spec,
        label=spec.label(),
        metrics=metrics,
        transitions={"train": train.transitions, "validation": val.transitions if held_out else 0},
        fit_seconds=seconds,
        lift_dim=model.lift_dim,
        dataset=info,
    )


def run_fit(
    trajs: Sequence[Trajectory],
    model: ModelSpec,
    dataset: DatasetSpec,
    progress: Progress | None = None,
) -> FitResult:
    """Fit one model on the training logs and score it on the held-out logs."""
    progress = progress or _noop
    progress(0.0, "building windows")
    train, val, held_out, info = _split(trajs, dataset, model.uses_phase)

    def stage(lo: float, hi: float) -> Progress:
        return lambda f, msg: progress(lo + (hi - lo) * f, msg)

    t0 = time.perf_counter()
    n = 8 if model.uses_phase else 6
    if model.kind == "integrator":
        fitted: DynamicsModel = IntegratorModel(model, dataset.dt)
    elif model.kind == "mlp":
        fitted = _mlp_fit(model, train, dataset.seed, stage(0.05, 0.85))
    elif model.kind == "se2_koopman":
        h = 5 if model.uses_phase else 3
        sums = se2_sums(se2_lifting(model), h, train, stage(0.05, 0.8))
        fitted = solve_from_sums(model, dataset.dt, sums, train)
    else:
        lift = lifting_for(model)
        nn = 6 if model.kind == "component_linear" else n
        sums = lifted_sums(lift, nn, train, stage(0.05, 0.8))
        fitted = solve_from_sums(model, dataset.dt, sums, train)
    seconds = time.perf_counter() - t0
    progress(0.85, "evaluating")
    result = _result(fitted, model, val, held_out, train, dataset, info, seconds)
    progress(1.0, "done")
    return result


def sweep_specs(
    base: ModelSpec, phase_available: bool, include_mlp: bool = True
) -> list[ModelSpec]:
    """The Table I grid: d in 1..3 x cross x trig x phase for Koopman (and for the SE(2)
    model), plus Linear PA/NP, Component-wise Linear, MLP PA/NP and the Integrator."""
    phases = (True, False) if phase_available else (False,)
    specs: list[ModelSpec] = []
    for kind in ("koopman", "se2_koopman"):
        for phase, d, cross, trig in product(phases, (1, 2, 3), (True, False), (True, False)):
            specs.append(replace(base, kind=kind, phase=phase, poly_degree=d, cross=cross,
                                 trig=trig))
    for phase in phases:
        specs.append(replace(base, kind="linear", phase=phase))
    specs.append(replace(base, kind="component_linear", phase=False))
    if include_mlp:
        for phase in phases:
            specs.append(replace(base, kind="mlp", phase=phase))
    specs.append(replace(base, kind="integrator", phase=False))
    return specs


def run_sweep(
    trajs: Sequence[Trajectory],
    dataset: DatasetSpec,
    base: ModelSpec | None = None,
    progress: Progress | None = None,
    include_mlp: bool = True,
) -> list[FitResult]:
    """Fit the whole grid on one split; results sorted by validation RMSE_phys."""
    progress = progress or _noop
    base = base or ModelSpec()
    phase = all(t.phase is not None for t in trajs) and len(trajs) > 0
    progress(0.0, "building windows")
    train, val, held_out, info = _split(trajs, dataset, phase)
    n = 8 if phase else 6
    h = 5 if phase else 3
    full = paper_lifting(3, True, True)
    t0 = time.perf_counter()
    lifted = lifted_sums(full, n, train, lambda f, m: progress(0.02 + 0.2 * f, m))
    t1 = time.perf_counter()
    se2 = se2_sums(full, h, train, lambda f, m: progress(0.22 + 0.08 * f, m))
    t2 = time.perf_counter()
    specs = sweep_specs(base, phase, include_mlp)
    results: list[FitResult] = []
    for i, spec in enumerate(specs):
        lo = 0.3 + 0.7 * i / len(specs)
        progress(lo, f"fitting {spec.label()} ({i + 1}/{len(specs)})")
        s0 = time.perf_counter()
        shared = 0.0
        if spec.kind == "integrator":
            model: DynamicsModel = IntegratorModel(spec, dataset.dt)
        elif spec.kind == "mlp":
            model = _mlp_fit(spec, train, dataset.seed,
                             lambda f, m, lo=lo: progress(lo + 0.7 / len(specs) * f, m))
        elif spec.kind == "se2_koopman":
            model, shared = solve_from_sums(spec, dataset.dt, se2, train), t2 - t1
        else:
            model, shared = solve_from_sums(spec, dataset.dt, lifted, train), t1 - t0
        seconds = time.perf_counter() - s0 + shared
        res = _result(model, spec, val, held_out, train, dataset, info, seconds)
        res.dataset = {**info, "shared_accumulation_seconds": shared}
        results.append(res)
    results.sort(key=lambda r: r.metrics["rmse_phys"])
    progress(1.0, "done")
    return results


def leaderboard(results: Sequence[FitResult]) -> list[dict[str, Any]]:
    """Rows in Table I's layout (one-step metrics), plus the 12-step rollout position error."""
    rows = []
    for r in results:
        m = r.metrics
        rows.append({
            "model": r.label,
            "kind": r.spec.kind,
            "phase": r.spec.uses_phase,
            "rmse_phys": m["rmse_phys"],
            "train_time_s": r.fit_seconds,
            "lift_dim": r.lift_dim,
            "rmse_pos": m["rmse_pos"],
            "rmse_vel": m["rmse_vel"],
            **{f"rmse_{k}": v for k, v in m["rmse"].items()},
            "rollout_rmse_pos_final": m["rollout_rmse_pos"][-1],
            "rollout_rmse_phys_final": m["rollout_rmse_phys"][-1],
        })
    return rows


def predict_world(
    model: DynamicsModel, state: np.ndarray, commands: np.ndarray
) -> dict[str, np.ndarray | None]:
    """Roll the model out from a world-frame state.

    ``state`` = [px, py, yaw, vx, vy, wz, phase] (phase may be NaN for models without phase).
    The state is expressed in the robot's own frame (origin at the robot, heading 0), as in
    training (section V-B), rolled out, and mapped back to the world frame.
    """
    state = np.asarray(state, dtype=np.float64).reshape(-1)
    commands = np.asarray(commands, dtype=np.float64)
    if state.shape[0] != 7:
        raise InvalidInput("state needs px, py, yaw, vx, vy, wz, phase", field="state")
    if commands.ndim != 2 or commands.shape[1] != 3 or commands.shape[0] < 1:
        raise InvalidInput("commands must be a non-empty list of [vx, vy, wz]", field="commands")
    if not np.all(np.isfinite(state[:6])):
        raise InvalidInput("state must be finite", field="state")
    if not np.all(np.isfinite(commands)):
        raise InvalidInput("commands must be finite", field="commands")
    local = np.zeros(model.state_dim)
    local[3:6] = state[3:6]
    if model.uses_phase:
        c = state[6]
        if not np.isfinite(c):
            raise InvalidInput("this model uses the gait phase: give state.phase",
                               field="state.phase")
        local[6], local[7] = np.sin(2 * np.pi * c), np.cos(2 * np.pi * c)
    traj = model.rollout(local[None], commands[None])[0]
    world = to_world(traj[:, :6], state[:3])
    phase = None
    if model.uses_phase:
        phase = np.mod(np.arctan2(traj[:, 6], traj[:, 7]) / (2 * np.pi), 1.0)
    return {"states": world, "phase": phase}
