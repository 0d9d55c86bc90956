"""The fitting workflows the service runs: one model, or the whole Table I sweep.

Every lifted-linear model (Koopman, Linear, Component-wise Linear) and every SE(2) model is a
closed-form regression on sums of outer products (paper eq. 1). All of them are sub-blocks of
the sums of the largest dictionary (Poly3 + Cross + Trig on the phase-augmented state): the
smaller dictionaries' features are a subset of its features, and the NP state is a subset of
the PA state. So a sweep makes one streaming pass over the data for each family and then solves
every grid point from the same sums.

A sweep's progress is weighted by expected work (:func:`stage_costs`): each stage (a family's
streaming pass, each grid member's solve and evaluation, each MLP's training) gets the share of
the fraction that its expected CPU time has of the whole, so the fraction shown when the
closed-form part is done is about the share of time it took (the MLPs' 400 epochs are most of a
default sweep), not 51 of 54 equal steps.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from itertools import product
from typing import Any, TypedDict

import numpy as np

from service.arrays import FloatArray
from service.errors import DatasetError, InvalidInput
from service.koopman.dataset import WindowSet, build_windows, split_by_trajectory
from service.koopman.edmd import NamedSums
from service.koopman.frames import to_world
from service.koopman.metrics import evaluate, rollout_score
from service.koopman.models import (
    DynamicsModel,
    SumsModel,
    label,
    lift_dim,
    model_class,
    model_from_arrays,
    uses_phase,
)
from service.koopman.models.base import Progress, Score
from service.koopman.models.mlp import parameter_count
from service.koopman.observables import paper_lifting
from service.koopman.spec import DatasetSpec, ModelSpec
from service.koopman.trajectory import Trajectory

__all__ = [
    "FitResult",
    "Prediction",
    "SweepCosts",
    "leaderboard",
    "model_from_arrays",
    "predict_world",
    "run_fit",
    "run_sweep",
    "stage_costs",
]

#: the dictionary a sweep accumulates once per sums family: every grid point's dictionary is a
#: sub-dictionary of it (Poly3 + Cross + Trig on the phase-augmented state)
SWEEP_DICTIONARY = paper_lifting(3, True, True)


# Expected CPU seconds (one core) of each stage of a sweep, per unit of work. Only their ratios
# matter (they weight the progress). They were fitted (least squares over the 104 closed-form
# stages) to the CPU time of every stage of two sweeps on this project's 2-core machine:
# ``benchmarks/bench_sweep_progress.py --synthetic 4 --epochs 20`` and ``--synthetic 8
# --epochs 5`` (150 s logs, 320k / 641k training transitions); its output lists each stage's
# CPU seconds against these estimates.
#: a family's streaming pass, per training transition and lifted dimension (the lifting
#: dominates; the Gram update is one BLAS call per chunk)
COST_SUMS = 1.24e-8
#: a closed-form grid member (or the integrator): fixed part (the solve, clipping's
#: eigen-decompositions) ...
COST_MEMBER = 0.01
#: ... plus, per evaluated point (one-step predictions and the steps of the 12-step rollouts of
#: the evaluation and of clipping's score), this much and this much per lifted dimension
COST_POINT, COST_EVAL = 9e-8, 1.5e-8
#: MLP training (torch, one thread, Adam): per optimiser step, per sample and epoch, and per
#: sample, epoch and network parameter (forward and backward); from timing train_mlp over batch
#: sizes 64-4096 and hidden sizes 16-128, scaled to the sweep's measured epochs
COST_MLP_STEP, COST_MLP_ROW, COST_MLP_MAC = 0.63e-3, 0.63e-6, 1.8e-10
#: the MLP's evaluation, per point and network parameter (numpy forward passes)
COST_MLP_EVAL = 1e-9
#: importing torch, paid by the first MLP of a process that has not imported it yet
COST_TORCH_IMPORT = 2.5
#: the evaluation's 12-step rollouts use at most this many windows (metrics.evaluate), the
#: clipping score at most this many (metrics.rollout_score)
EVAL_ROLLOUT_WINDOWS, SCORE_ROLLOUT_WINDOWS = 20_000, 2000


@dataclass(frozen=True)
class SweepCosts:
    """Expected CPU seconds of a sweep's stages (:func:`stage_costs`)."""

    #: sums family -> its streaming pass over the training windows
    sums: dict[str, float]
    #: one per grid member, in the order of ``sweep_specs``
    members: list[float]

    @property
    def total(self) -> float:
        return sum(self.sums.values()) + sum(self.members)


def stage_costs(specs: Sequence[ModelSpec], n_train: int, n_val: int,
                dataset: DatasetSpec, *, torch_loaded: bool | None = None) -> SweepCosts:
    """Expected CPU seconds of each stage of a sweep over ``specs`` with ``n_train`` training
    and ``n_val`` evaluation transitions (windows of ``dataset.window``). With ``points`` = the
    n_val one-step predictions plus the 12 steps of min(val windows, 20000) evaluation rollouts
    and of min(train windows, 2000) clipping-score rollouts:

    * a family's pass: COST_SUMS x n_train x D, D the family's largest lifted dimension;
    * a closed-form member of lifted dimension p (state + 3 for the unlifted kinds):
      COST_MEMBER + points x (COST_POINT + COST_EVAL x p);
    * an MLP of ``params`` weights: epochs x (steps x COST_MLP_STEP + n x (COST_MLP_ROW +
      COST_MLP_MAC x params)) with n = min(max_train_samples, n_train) and steps = ceil(n /
      batch_size), plus COST_MLP_EVAL x points x params, plus COST_TORCH_IMPORT for the first
      one when torch is not imported yet (``torch_loaded``; None: whether it is now).
    """
    per_window = max(dataset.window - 1, 1)
    horizon = min(dataset.rollout_horizon, per_window)
    points = (n_val + min(n_val // per_window, EVAL_ROLLOUT_WINDOWS) * horizon
              + min(n_train // per_window, SCORE_ROLLOUT_WINDOWS) * horizon)
    dims: dict[str, int] = {}
    members: list[float] = []
    if torch_loaded is None:
        torch_loaded = "torch" in sys.modules
    for spec in specs:
        cls = model_class(spec.kind)
        p = lift_dim(spec) or cls.state_dim_for(spec) + 3
        if spec.kind == "mlp":
            n = min(spec.max_train_samples, n_train)
            steps = -(-n // spec.batch_size)
            params = parameter_count(spec, p, p - 3)  # [state; u] -> hidden -> state
            cost = (spec.epochs * (steps * COST_MLP_STEP
                                   + n * (COST_MLP_ROW + COST_MLP_MAC * params))
                    + COST_MLP_EVAL * points * params
                    + (0.0 if torch_loaded else COST_TORCH_IMPORT))
            torch_loaded = True
        else:
            cost = COST_MEMBER + points * (COST_POINT + COST_EVAL * p)
            if issubclass(cls, SumsModel):
                dims[cls.sums_family] = max(dims.get(cls.sums_family, 0), p)
        members.append(cost)
    return SweepCosts(sums={f: COST_SUMS * n_train * d for f, d in dims.items()},
                      members=members)


class _Ledger:
    """Progress over consecutive stages of known expected cost: a stage of cost c that starts
    after work w covers [w / total, (w + c) / total] of the fraction."""

    def __init__(self, progress: Progress, total: float) -> None:
        self.progress = progress
        self.total = max(total, 1e-12)
        self.done = 0.0

    def stage(self, cost: float) -> Progress:
        lo = min(self.done / self.total, 1.0)
        self.done += cost
        return _stage(self.progress, lo, min(self.done / self.total, 1.0))


def _noop(fraction: float, message: str) -> None:
    return None


def _stage(progress: Progress, lo: float, hi: float) -> Progress:
    """``progress`` rescaled so that [0, 1] maps to [lo, hi] (1 to exactly ``hi``, where the
    next stage starts: the fraction never steps back by a rounding)."""
    return lambda f, msg: progress(min(hi, lo + (hi - lo) * f), msg)


def _scorer(train: WindowSet) -> Score:
    """Spectral clipping picks its route by the rollout error on a sample of the training
    windows (``metrics.rollout_score``), never by the validation data."""
    return lambda m: rollout_score(m, train)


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
        label=label(spec),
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
    train, val, held_out, info = _split(trajs, dataset, uses_phase(model))
    t0 = time.perf_counter()
    fitted = model_class(model.kind).fit(model, train, seed=dataset.seed,
                                         progress=_stage(progress, 0.05, 0.8),
                                         score=_scorer(train))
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


def _family_sums(
    specs: Sequence[ModelSpec], phase: bool, train: WindowSet, ledger: _Ledger,
    costs: SweepCosts,
) -> tuple[dict[str, NamedSums], dict[str, float]]:
    """One pass over ``train`` per sums family among ``specs`` (in order of appearance), with
    the sweep's dictionary; returns the sums and the seconds each family took."""
    families: dict[str, type[SumsModel]] = {}
    for spec in specs:
        cls = model_class(spec.kind)
        if issubclass(cls, SumsModel):
            families.setdefault(cls.sums_family, cls)
    sums: dict[str, NamedSums] = {}
    seconds: dict[str, float] = {}
    for family, cls in families.items():
        t0 = time.perf_counter()
        sums[family] = cls.statistics(SWEEP_DICTIONARY, phase, train,
                                      ledger.stage(costs.sums[family]))
        seconds[family] = time.perf_counter() - t0
    return sums, seconds


def run_sweep(
    trajs: Sequence[Trajectory],
    dataset: DatasetSpec,
    base: ModelSpec | None = None,
    progress: Progress | None = None,
    include_mlp: bool = True,
    after_each: float = 0.0,
) -> list[FitResult]:
    """Fit the whole grid on one split; results sorted by validation RMSE_phys.

    The closed-form kinds solve from their family's shared sums (``shared_accumulation_seconds``
    in each result's ``dataset`` is the time of that pass); the others fit on the windows.
    ``progress`` is weighted by each stage's expected work (:func:`stage_costs`). The
    caller's work after the sweep, ``after_each`` expected seconds per result (a job stores
    each model), is counted in the total: the sweep then ends at the fraction before it
    ("fitted") and leaves the rest to the caller; with 0 it ends at 1.0 ("done").
    """
    progress = progress or _noop
    base = base or ModelSpec()
    phase = all(t.phase is not None for t in trajs) and len(trajs) > 0
    progress(0.0, "building windows")
    train, val, held_out, info = _split(trajs, dataset, phase)
    specs = sweep_specs(base, phase, include_mlp)
    costs = stage_costs(specs, train.transitions, val.transitions, dataset)
    ledger = _Ledger(progress, costs.total + after_each * len(specs))
    sums, sum_seconds = _family_sums(specs, phase, train, ledger, costs)
    results: list[FitResult] = []
    for i, spec in enumerate(specs):
        stage = ledger.stage(costs.members[i])
        stage(0.0, f"fitting {label(spec)} ({i + 1}/{len(specs)})")
        s0 = time.perf_counter()
        cls = model_class(spec.kind)
        shared = 0.0
        if issubclass(cls, SumsModel):
            model = cls.from_statistics(spec, dataset.dt, sums[cls.sums_family], _scorer(train))
            shared = sum_seconds[cls.sums_family]
        else:
            model = cls.fit(spec, train, seed=dataset.seed, score=_scorer(train),
                            progress=stage)
        seconds = time.perf_counter() - s0 + shared
        res = _result(model, spec, val, held_out, train, dataset, info, seconds)
        res.dataset = {**info, "shared_accumulation_seconds": shared}
        results.append(res)
    results.sort(key=lambda r: r.metrics["rmse_phys"])
    if after_each > 0:
        ledger.stage(0.0)(0.0, "fitted")
    else:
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
            "phase": uses_phase(r.spec),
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


class Prediction(TypedDict):
    """What :func:`predict_world` returns."""

    states: FloatArray  # (H + 1, 6) world [px, py, yaw, vx, vy, wz]
    phase: FloatArray | None  # (H + 1,) gait clock in [0, 1), None for models without phase


def predict_world(model: DynamicsModel, state: FloatArray, commands: FloatArray) -> Prediction:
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
    local = model.local_state(state)
    traj = model.rollout(local[None], commands[None])[0]
    world = to_world(traj[:, :6], state[:3])
    phase = None
    if model.uses_phase:
        phase = np.mod(np.arctan2(traj[:, 6], traj[:, 7]) / (2 * np.pi), 1.0)
    return {"states": world, "phase": phase}
