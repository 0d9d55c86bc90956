import io
import time
from dataclasses import replace

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from service.errors import InvalidInput
from service.koopman.dataset import build_windows
from service.koopman.fitting import (
    leaderboard,
    model_from_arrays,
    predict_world,
    run_fit,
    run_sweep,
    stage_costs,
    sweep_specs,
)
from service.koopman.models import LiftedLinearModel, label, uses_phase
from service.koopman.observables import paper_lifting
from service.koopman.spec import MODEL_KINDS, DatasetSpec, ModelSpec
from service.koopman.trajectory import Trajectory, model_state_dim
from tests.helpers import npz_bytes, synthetic_trajectory

DS = DatasetSpec(window=13, window_stride=5, validation_fraction=0.25, seed=1)


@pytest.fixture(scope="module")
def trajs() -> list[Trajectory]:
    return [synthetic_trajectory(i, duration=40.0) for i in range(8)]


def _spec(kind: str) -> ModelSpec:
    return ModelSpec(kind=kind, epochs=3, max_train_samples=5000)


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_every_kind_fits_scores_and_round_trips_through_npz(kind: str, trajs) -> None:
    res = run_fit(trajs, _spec(kind), DS)
    m = res.metrics
    assert m["split"] == "validation"
    assert len(m["rollout_rmse_pos"]) == 12 and len(m["rollout_rmse_phys_std"]) == 12
    assert all(np.isfinite(v) for v in m["rmse"].values())
    assert res.transitions["validation"] == m["transitions"] > 0
    buf = io.BytesIO(npz_bytes(res.model.to_arrays()))
    with np.load(buf, allow_pickle=False) as f:
        loaded = model_from_arrays(dict(f))
    x0 = np.zeros((2, res.model.state_dim))
    x0[:, 3] = [0.2, -0.1]
    if res.model.state_dim == 8:
        x0[:, 7] = 1.0
    U = np.full((2, 5, 3), 0.3)
    np.testing.assert_array_equal(loaded.rollout(x0, U), res.model.rollout(x0, U))


def _lifted_rows(trajs, ds, spec: ModelSpec) -> tuple[np.ndarray, np.ndarray]:
    n = model_state_dim(uses_phase(spec))
    lift = paper_lifting(spec.poly_degree, spec.cross, spec.trig) if spec.kind == "koopman" \
        else paper_lifting(1, False, False, constant=False)
    ws = build_windows(trajs, ds, phase=uses_phase(spec))
    rows_psi, rows_next = [], []
    for x, u in ws.iter_chunks(4096):
        w, L = x.shape[:2]
        phi = lift.transform(x.reshape(w * L, n)).reshape(w, L, -1)
        rows_psi.append(np.concatenate([phi[:, :-1], u], axis=2).reshape(-1, phi.shape[2] + 3))
        rows_next.append(phi[:, 1:].reshape(-1, phi.shape[2]))
    return np.concatenate(rows_psi), np.concatenate(rows_next)


def _fit_and_lstsq(
    trajs: list[Trajectory], spec: ModelSpec
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Our [A B] of an unclipped fit on all logs, numpy's lstsq K on the same lifted rows,
    and those rows (psi, next)."""
    ds = replace(DS, validation_fraction=0.0)
    res = run_fit(trajs, spec, ds)
    psi, nxt = _lifted_rows(trajs, ds, spec)
    K = np.linalg.lstsq(psi, nxt, rcond=None)[0].T
    assert isinstance(res.model, LiftedLinearModel)
    return np.hstack([res.model.A, res.model.B]), K, psi, nxt


def test_linear_ab_equal_numpy_lstsq(trajs) -> None:
    ours, K, _, _ = _fit_and_lstsq(trajs, ModelSpec(kind="linear", phase=True,
                                                    spectral_clipping=False))
    np.testing.assert_allclose(ours, K, atol=1e-8)


def test_koopman_ab_agree_with_numpy_lstsq_on_the_same_lifted_data(trajs) -> None:
    ours, K, psi, nxt = _fit_and_lstsq(trajs, ModelSpec(kind="koopman", phase=False,
                                                        spectral_clipping=False))
    # The paper's closed form goes through the Gram matrix Y, whose condition number is the
    # square of the lifted data's (here ~1e6 -> ~1e12), so K itself agrees only where it is
    # well determined; the fitted values and the residual agree to that precision.
    np.testing.assert_allclose(psi @ ours.T, psi @ K.T, atol=1e-4)
    r_ours = np.linalg.norm(psi @ ours.T - nxt)
    r_ref = np.linalg.norm(psi @ K.T - nxt)
    assert r_ours == pytest.approx(r_ref, rel=1e-6)
    np.testing.assert_allclose(ours[:6, :6], K[:6, :6], rtol=1e-3, atol=1e-3)


def test_se2_model_recovers_an_exact_structured_system() -> None:
    # Step-level system: v_{k+1} = a v_k + b u_k, constant body velocity within each 0.5 s
    # step and no rotation, so the step displacement is exactly dt * [vx, vy, 0]: linear in z.
    rng = np.random.default_rng(0)
    trajs = []
    for seed in range(4):
        steps, rate, dt = 80, 50, 0.5
        u = rng.uniform(-0.5, 0.5, (steps, 3))
        u[:, 2] = 0.0
        v = np.zeros((steps + 1, 3))
        for k in range(steps):
            v[k + 1] = 0.6 * v[k] + 0.4 * u[k]
        n = steps * 25 + 1
        t = np.arange(n) / rate
        k_of = np.minimum(np.arange(n) // 25, steps - 1)
        yaw = np.full(n, rng.uniform(-3, 3))
        vel = v[np.arange(n) // 25]
        pos = np.zeros((n, 2))
        for i in range(1, n):
            c, s = np.cos(yaw[0]), np.sin(yaw[0])
            vb = vel[i - 1]
            pos[i] = pos[i - 1] + (1 / rate) * np.array([c * vb[0] - s * vb[1],
                                                          s * vb[0] + c * vb[1]])
        del seed, dt
        state = np.column_stack([pos, yaw, vel])
        trajs.append(Trajectory(t, state, u[k_of]))
    ds = DatasetSpec(window=13, window_stride=25, validation_fraction=0.25)
    res = run_fit(trajs, ModelSpec(kind="se2_koopman", phase=False, poly_degree=1,
                                   cross=False, trig=False), ds)
    assert res.metrics["rollout_rmse_pos"][-1] < 1e-8
    assert res.metrics["rmse_phys"] < 1e-8


def test_structured_model_beats_paper_models_at_12_steps_on_lagged_walker(trajs) -> None:
    ds = replace(DS, window=16)
    roll = {k: run_fit(trajs, ModelSpec(kind=k), ds).metrics["rollout_rmse_pos"][-1]
            for k in ("koopman", "linear", "se2_koopman", "integrator")}
    assert roll["se2_koopman"] < 0.5 * roll["linear"]
    assert roll["se2_koopman"] < roll["integrator"]
    assert roll["se2_koopman"] < roll["koopman"]


def test_sweep_covers_the_grid_sorted_and_matches_single_fits(trajs) -> None:
    base = ModelSpec(epochs=2, max_train_samples=3000)
    results = run_sweep(trajs, DS, base)
    labels = [r.label for r in results]
    assert len(results) == 24 + 24 + 2 + 1 + 2 + 1
    for name in ("Koopman-PA (Poly3+Cross+Trig)", "Koopman-NP (Poly3+Cross)", "Linear-PA",
                 "Linear-NP", "Component-Wise Linear", "MLP-PA", "MLP-NP", "Integrator",
                 "SE2-Koopman-PA (Poly3+Cross+Trig)"):
        assert name in labels
    phys = [r.metrics["rmse_phys"] for r in results]
    assert phys == sorted(phys)
    dims = {r.label: r.lift_dim for r in results}
    assert dims["Koopman-PA (Poly3+Cross+Trig)"] == 72 and dims["Koopman-NP (Poly3+Cross)"] == 37
    # The shared-sums shortcut solves exactly the problem a single fit solves.
    for spec in (ModelSpec(kind="koopman", phase=False, poly_degree=2, trig=True, cross=True),
                 ModelSpec(kind="linear", phase=True), ModelSpec(kind="component_linear")):
        single = run_fit(trajs, spec, DS)
        swept = next(r for r in results if r.label == label(spec))
        # Same regression, summed in another order: K agrees to the Gram's conditioning and
        # the predictions (what the metrics measure) more tightly: 1e-4 relative with the
        # polynomial lift under numpy 2.4's OpenBLAS (1e-7 before); another regression (wrong
        # sums, a missing observable) moves rmse_phys by percents.
        assert isinstance(swept.model, LiftedLinearModel)
        assert isinstance(single.model, LiftedLinearModel)
        np.testing.assert_allclose(swept.model.A, single.model.A, rtol=1e-3, atol=1e-2)
        assert swept.metrics["rmse_phys"] == pytest.approx(single.metrics["rmse_phys"], rel=1e-3)
    rows = leaderboard(results)
    assert rows[0]["rmse_phys"] == phys[0] and "rmse_yaw" in rows[0]


def test_sweep_progress_is_monotone_ends_at_one_and_follows_the_work(trajs) -> None:
    """The sweep's progress is weighted by expected work (fitting.stage_costs): when the MLPs
    start, the fraction shown is about the share of the CPU time spent so far (with every
    member weighing the same it was 51/54 = 0.96, the MLPs then taking most of the time).
    One BLAS thread, as in the fit workers, so CPU time is one core's work."""
    seen: list[tuple[float, float, str]] = []
    with threadpool_limits(1):
        c0 = time.process_time()
        run_sweep(trajs, DS, ModelSpec(epochs=25, max_train_samples=20_000),
                  progress=lambda f, m: seen.append((time.process_time() - c0, f, m)))
        cpu = time.process_time() - c0
    fractions = [f for _, f, _ in seen]
    assert fractions == sorted(fractions) and fractions[0] == 0.0 and fractions[-1] == 1.0
    t_mlp, f_mlp = next((t, f) for t, f, m in seen if m.startswith("fitting MLP"))
    share = t_mlp / cpu
    assert 0.15 < share < 0.85, share  # the premise: the MLPs are a real part of the work
    assert abs(f_mlp - share) < 0.15, f"shown {f_mlp:.2f} when {share:.2f} of the work was done"


def test_stage_costs_grow_with_the_work() -> None:
    """More data costs more everywhere; more epochs cost more for the MLPs only."""
    specs = sweep_specs(ModelSpec(), True)
    small = stage_costs(specs, 10_000, 3_000, DatasetSpec(), torch_loaded=True)
    big = stage_costs(specs, 100_000, 30_000, DatasetSpec(), torch_loaded=True)
    long = stage_costs(sweep_specs(ModelSpec(epochs=800), True), 10_000, 3_000, DatasetSpec(),
                       torch_loaded=True)
    assert all(b > a for a, b in zip(small.members, big.members, strict=True))
    assert all(big.sums[f] > small.sums[f] for f in small.sums) and set(small.sums) == {
        "lifted", "se2"}
    for spec, a, b in zip(specs, small.members, long.members, strict=True):
        assert (b > a) if spec.kind == "mlp" else (b == a), spec.kind
    cold = stage_costs(specs, 10_000, 3_000, DatasetSpec(), torch_loaded=False)
    assert cold.total > small.total  # the first MLP pays for importing torch


def test_predict_world_is_equivariant_and_validates(trajs) -> None:
    model = run_fit(trajs, ModelSpec(kind="se2_koopman"), DS).model
    cmds = np.tile([0.5, 0.0, 0.3], (6, 1))
    a = predict_world(model, np.array([0, 0, 0, 0.4, 0, 0.1, 0.25]), cmds)
    b = predict_world(model, np.array([3, -2, 1.0, 0.4, 0, 0.1, 0.25]), cmds)
    c, s = np.cos(1.0), np.sin(1.0)
    moved = a["states"][:, :2] @ np.array([[c, s], [-s, c]]) + [3, -2]
    np.testing.assert_allclose(b["states"][:, :2], moved, atol=1e-12)
    assert a["phase"] is not None and a["phase"].min() >= 0 and a["phase"].max() < 1
    with pytest.raises(InvalidInput) as e:
        predict_world(model, np.array([0, 0, 0, 0, 0, 0, np.nan]), cmds)
    assert e.value.field == "state.phase"
    with pytest.raises(InvalidInput):
        predict_world(model, np.zeros(7), np.zeros((3, 2)))
