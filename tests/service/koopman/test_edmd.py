import numpy as np
import pytest

from service.errors import FitError
from service.koopman.edmd import GramAccumulator
from service.koopman.models.lifted import accumulate_lifted
from service.koopman.observables import Identity, Lifting, paper_lifting


def _chunks(x: np.ndarray, u: np.ndarray, size: int):
    for i in range(0, x.shape[0], size):
        yield x[i : i + size], u[i : i + size]


def test_known_linear_system_is_recovered_exactly() -> None:
    rng = np.random.default_rng(1)
    n, W, L = 6, 400, 8
    A = rng.normal(size=(n, n)) * 0.3
    B = rng.normal(size=(n, 3))
    x = np.zeros((W, L, n))
    x[:, 0] = rng.normal(size=(W, n))
    u = rng.normal(size=(W, L - 1, 3))
    for k in range(L - 1):
        x[:, k + 1] = x[:, k] @ A.T + u[:, k] @ B.T
    acc = accumulate_lifted(Lifting((Identity(),)), n, _chunks(x, u, 37))
    K = acc.solve()
    np.testing.assert_allclose(K[:, :n], A, atol=1e-8)
    np.testing.assert_allclose(K[:, n:], B, atol=1e-8)


def test_known_koopman_invariant_lifting_is_recovered_exactly() -> None:
    # x' = a x has the finite Koopman-invariant dictionary [x, x^2, x^3, 1]:
    # (x^k)' = a^k x^k, so A = diag(a, a^2, a^3, 1) and B = 0 (commands have no effect).
    a = 0.9
    rng = np.random.default_rng(2)
    W, L = 300, 6
    x = np.zeros((W, L, 1))
    x[:, 0, 0] = rng.uniform(-1.5, 1.5, W)
    for k in range(L - 1):
        x[:, k + 1] = a * x[:, k]
    u = rng.normal(size=(W, L - 1, 3))
    acc = accumulate_lifted(paper_lifting(3, True, False), 1, _chunks(x, u, 50))
    K = acc.solve()
    np.testing.assert_allclose(K[:, :4], np.diag([a, a**2, a**3, 1.0]), atol=1e-8)
    np.testing.assert_allclose(K[:, 4:], 0.0, atol=1e-8)


def test_streaming_merge_equals_one_pass_and_matches_numpy_lstsq() -> None:
    rng = np.random.default_rng(3)
    psi = rng.normal(size=(1000, 10))
    target = psi @ rng.normal(size=(10, 4)) + 0.01 * rng.normal(size=(1000, 4))
    a, b = GramAccumulator(10, 4), GramAccumulator(10, 4)
    a.update(psi[:600], target[:600])
    b.update(psi[600:], target[600:])
    whole = GramAccumulator(10, 4)
    whole.update(psi, target)
    merged = a.merge(b)
    assert merged.count == 1000
    np.testing.assert_allclose(merged.solve(), whole.solve(), rtol=1e-12, atol=1e-12)
    ref = np.linalg.lstsq(psi, target, rcond=None)[0].T
    np.testing.assert_allclose(whole.solve(), ref, atol=1e-10)


def test_subset_solve_equals_solving_the_subset_alone() -> None:
    rng = np.random.default_rng(4)
    psi = rng.normal(size=(500, 6))
    target = rng.normal(size=(500, 3))
    acc = GramAccumulator(6, 3)
    acc.update(psi, target)
    sub = GramAccumulator(3, 1)
    sub.update(psi[:, [0, 2, 5]], target[:, [1]])
    np.testing.assert_allclose(
        acc.solve(features=np.array([0, 2, 5]), targets=np.array([1])), sub.solve(), atol=1e-12
    )


def test_rank_deficient_gram_gives_finite_min_norm_fit_and_ridge_shrinks() -> None:
    rng = np.random.default_rng(5)
    ang = rng.uniform(0, 2 * np.pi, 400)
    # sin^2 + cos^2 == 1: the features are linearly dependent, as with phase augmentation.
    psi = np.column_stack([np.sin(ang) ** 2, np.cos(ang) ** 2, np.ones(400), rng.normal(size=400)])
    target = (2.0 + 3.0 * psi[:, 3])[:, None]
    acc = GramAccumulator(4, 1)
    acc.update(psi, target)
    K = acc.solve()
    assert np.all(np.isfinite(K))
    np.testing.assert_allclose(psi @ K.T, target, atol=1e-8)
    K_ridge = acc.solve(ridge=1.0)
    assert np.linalg.norm(K_ridge) < np.linalg.norm(K)


def test_empty_accumulator_is_a_fit_error() -> None:
    with pytest.raises(FitError):
        GramAccumulator(3, 2).solve()


@pytest.mark.parametrize(("w", "L"), [(1, 2), (1, 7), (5, 2), (13, 9)])
def test_update_windows_equals_the_sums_over_compacted_transitions(w: int, L: int) -> None:
    # The in-place window sums (whole-buffer products minus the non-transition terms) must equal
    # the plain sums over psi_k = F[:, k] and targets F[:p, k + 1] inside each window.
    rng = np.random.default_rng(11)
    p, m = 5, 2
    scale = np.array([1.0, 3.0, 0.1, 10.0, 1.0, 2.0, 0.5])[:, None, None]
    F = rng.normal(size=(p + m, w, L)) * scale
    F[p:, :, -1] = 0.0  # the last step of a window has no command
    psi = F[:, :, :-1].reshape(p + m, -1)
    target = F[:p, :, 1:].reshape(p, -1)
    ref = GramAccumulator(p + m, p)
    ref.update(psi.T, target.T)
    got = GramAccumulator(p + m, p)
    got.update_windows(np.ascontiguousarray(F.reshape(p + m, -1)), L)
    assert got.count == ref.count == w * (L - 1)
    np.testing.assert_allclose(got.G, ref.G, rtol=1e-12, atol=1e-11)
    np.testing.assert_allclose(got.H, ref.H, rtol=1e-12, atol=1e-11)
    np.testing.assert_array_equal(got.G, got.G.T)


def test_update_windows_is_exact_where_the_last_steps_dominate() -> None:
    """A feature of 1e-3 at every transition's regressor and 1e8 at the windows' last steps:
    G's entry is w x 1e-6 exactly (the copy-free form, F F^T minus the last columns' products,
    cancelled it to garbage, even below zero)."""
    w, L = 50, 2
    F = np.zeros((2, w, L))
    F[0, :, 0], F[0, :, 1] = 1e-3, 1e8
    F[1, :, 0] = 1.0  # a command, zero at the last step
    acc = GramAccumulator(2, 1)
    acc.update_windows(np.ascontiguousarray(F.reshape(2, -1)), L)
    assert acc.G[0, 0] == pytest.approx(w * 1e-6, rel=1e-12)
    assert acc.H[0, 0] == pytest.approx(w * 1e-3 * 1e8, rel=1e-12)


def test_update_windows_rejects_a_buffer_that_is_not_whole_windows() -> None:
    with pytest.raises(ValueError, match="n_features"):
        GramAccumulator(3, 2).update_windows(np.zeros((3, 10)), 4)


def test_accumulate_lifted_matches_the_dense_lifted_sums() -> None:
    # The streaming path against the formula with the whole lifted data materialised.
    rng = np.random.default_rng(12)
    W, L, n = 40, 6, 3
    x = rng.normal(size=(W, L, n + 1))  # an extra column the lifting must ignore
    u = rng.normal(size=(W, L - 1, 3))
    lift = paper_lifting(3, True, True)
    acc = accumulate_lifted(lift, n, _chunks(x, u, 7))
    phi = lift.transform(x[:, :, :n].reshape(-1, n)).reshape(W, L, -1)
    psi = np.concatenate([phi[:, :-1], u], axis=2).reshape(W * (L - 1), -1)
    target = phi[:, 1:].reshape(W * (L - 1), -1)
    np.testing.assert_allclose(acc.G, psi.T @ psi, rtol=1e-11, atol=1e-9)
    np.testing.assert_allclose(acc.H, target.T @ psi, rtol=1e-11, atol=1e-9)
