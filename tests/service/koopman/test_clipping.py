import numpy as np
import pytest

from service.koopman.clipping import clip_eigen, clip_schur, spectral_clip


def _matrix_with_spectrum(lam_real: list[float], pairs: list[complex], seed: int) -> np.ndarray:
    """A real matrix with the given eigenvalues and a random (well-conditioned) basis."""
    blocks = [np.array([[v]]) for v in lam_real]
    for z in pairs:
        blocks.append(np.array([[z.real, -z.imag], [z.imag, z.real]]))
    n = sum(b.shape[0] for b in blocks)
    D = np.zeros((n, n))
    i = 0
    for b in blocks:
        D[i : i + b.shape[0], i : i + b.shape[0]] = b
        i += b.shape[0]
    V = np.random.default_rng(seed).normal(size=(n, n)) + 3 * np.eye(n)
    return V @ D @ np.linalg.inv(V)


def _sorted(z: np.ndarray) -> np.ndarray:
    return np.sort_complex(np.round(z, 10))


INSIDE_REAL = [0.5, -0.3, 0.9]
INSIDE_PAIR = [0.6 + 0.3j]
OUTSIDE_REAL = [1.4, -1.1]
OUTSIDE_PAIR = [1.2 + 0.5j]


@pytest.mark.parametrize("route", ["eigen", "schur"])
def test_clipping_moves_outside_eigenvalues_to_unit_circle_and_keeps_inside(route: str) -> None:
    A = _matrix_with_spectrum(INSIDE_REAL + OUTSIDE_REAL, INSIDE_PAIR + OUTSIDE_PAIR, seed=0)
    Ac = clip_eigen(A)[0] if route == "eigen" else clip_schur(A)
    assert np.isrealobj(Ac)
    lam = np.linalg.eigvals(Ac)
    assert np.max(np.abs(lam)) <= 1 + 1e-9
    expected = [*INSIDE_REAL, 1.0, -1.0]
    z = OUTSIDE_PAIR[0] / abs(OUTSIDE_PAIR[0])
    expected_c = np.array([*expected, INSIDE_PAIR[0], INSIDE_PAIR[0].conjugate(), z, z.conjugate()])
    np.testing.assert_allclose(_sorted(lam), _sorted(expected_c), atol=1e-8)


def test_eigen_route_keeps_eigenvectors() -> None:
    A = _matrix_with_spectrum([0.5, 1.5], [], seed=1)
    Ac, cond = clip_eigen(A)
    lam, V = np.linalg.eig(A)
    for i in range(2):
        target = lam[i] / abs(lam[i]) if abs(lam[i]) > 1 else lam[i]
        np.testing.assert_allclose(Ac @ V[:, i], target * V[:, i], atol=1e-10)
    assert cond < 100


def test_stable_matrix_is_untouched() -> None:
    A = _matrix_with_spectrum([0.5, -0.2], [0.3 + 0.4j], seed=2)
    Ac, rep = spectral_clip(A)
    assert rep.route == "none" and rep.clipped == 0
    np.testing.assert_array_equal(Ac, A)


def test_well_conditioned_matrix_takes_the_paper_route() -> None:
    A = _matrix_with_spectrum(INSIDE_REAL + OUTSIDE_REAL, OUTSIDE_PAIR, seed=3)
    _Ac, rep = spectral_clip(A)
    assert rep.route == "eigen"
    assert rep.clipped == 4 and rep.spectral_radius_after <= 1 + 1e-9


def test_defective_matrix_falls_back_to_schur_without_garbage() -> None:
    # A Jordan block (defective: one eigenvector for a double eigenvalue 1.2) next to a stable
    # part; V is numerically singular, so clipping through V^-1 would be garbage.
    J = np.array([[1.2, 1.0, 0.0], [0.0, 1.2, 0.0], [0.0, 0.0, 0.5]])
    Q = np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))[0]
    A = Q @ J @ Q.T
    Ac, rep = spectral_clip(A)
    assert rep.route == "schur"
    assert "ill-conditioned" in rep.reason
    assert np.all(np.isfinite(Ac))
    lam = np.linalg.eigvals(Ac)
    assert np.max(np.abs(lam)) <= 1 + 1e-9
    assert np.min(np.abs(lam - 0.5)) < 1e-9
    # The orthogonal route changes A by no more than the eigenvalue moves themselves need.
    assert rep.frobenius_change < 1.0


def test_ill_conditioned_basis_uses_schur_and_bounds_the_change() -> None:
    rng = np.random.default_rng(5)
    n = 12
    V = rng.normal(size=(n, n))
    V[:, 1] = V[:, 0] + 1e-6 * rng.normal(size=n)  # nearly parallel eigenvectors
    # no eigenvalue exactly on the circle: with cond(V) ~ 1e7 an unclipped lambda = 1 comes back
    # from eigvals as 1 + 2e-8 (rounding, not clipping; seen with numpy 2.4's LAPACK)
    lam = np.linspace(0.25, 1.35, n)
    A = V @ np.diag(lam) @ np.linalg.inv(V)
    Ac, rep = spectral_clip(A)
    assert rep.eigvec_condition > 1e4
    assert rep.route == "schur"
    assert np.max(np.abs(np.linalg.eigvals(Ac))) <= 1 + 1e-9
    assert rep.eigen_route_frobenius_change is not None
    assert rep.frobenius_change <= rep.eigen_route_frobenius_change


def test_score_picks_the_route_that_damages_the_model_least() -> None:
    A = _matrix_with_spectrum([*INSIDE_REAL, *OUTSIDE_REAL], OUTSIDE_PAIR, seed=6)
    Ae, _ = clip_eigen(A)
    As = clip_schur(A)
    # A score that prefers whichever candidate is closer to the Schur result, then the eigen.
    for target, route in ((As, "schur"), (Ae, "eigen")):

        def closer(M: np.ndarray, t: np.ndarray = target) -> float:
            return float(np.linalg.norm(M - t))

        out, rep = spectral_clip(A, score=closer)
        assert rep.route == route
        assert rep.score_schur is not None and rep.score_eigen is not None
        assert np.max(np.abs(np.linalg.eigvals(out))) <= 1 + 1e-9


def test_scaled_schur_route_keeps_eigenvalues() -> None:
    A = _matrix_with_spectrum([*INSIDE_REAL, *OUTSIDE_REAL], OUTSIDE_PAIR, seed=7)
    scale = np.array([1.0, 10.0, 100.0, 0.1, 1.0, 5.0, 2.0])
    Ae, _ = clip_eigen(A)
    out, rep = spectral_clip(A, scale=scale,
                             score=lambda M: 1.0 if np.allclose(M, Ae) else 0.0)
    assert rep.route == "schur"
    lam = np.linalg.eigvals(out)
    assert np.max(np.abs(lam)) <= 1 + 1e-9
    for v in INSIDE_REAL:
        assert np.min(np.abs(lam - v)) < 1e-8
