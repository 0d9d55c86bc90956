"""Spectral clipping of a learned state matrix (paper section IV-A, after Guo et al. 2026).

Given A = V diag(lambda) V^-1, every eigenvalue with |lambda| > 1 is replaced by
lambda / |lambda| with the eigenvectors unchanged, giving a system whose spectrum lies in the
closed unit disc. Conjugate pairs stay conjugate, so the result is real.

The eigenbasis route amplifies rounding (and the clipping itself) by cond(V). Learned Koopman
matrices are often close to defective (a G1 probe saw cond(V) ~ 5e5, and clipping through V
changed entries of A by up to ~850). So both routes are computed whenever clipping is needed:

* ``eigen``: V diag(clip(lambda)) V^-1, the paper's recipe;
* ``schur``: in the real Schur form A = Z T Z^T (Z orthogonal), each 1x1 diagonal block t with
  |t| > 1 becomes sign(t), each 2x2 block whose conjugate pair has modulus r > 1 is divided by
  r. The eigenvalues move exactly as in the paper's recipe (blocks are the eigenvalues) while
  the change to A is bounded by the orthogonal transform: ||dA||_F = ||dT||_F. Invariant
  subspaces are kept; eigenvectors of the clipped blocks' neighbours may shift slightly.

The eigen route is used when cond(V) <= ``cond_limit`` and its change to A is not much larger
than the Schur route's; otherwise the Schur route. The report says which, and why.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import scipy.linalg

from service.arrays import ComplexArray, FloatArray


@dataclass(frozen=True)
class ClipReport:
    route: str  # "none" | "eigen" | "schur"
    clipped: int
    spectral_radius_before: float
    spectral_radius_after: float
    eigvec_condition: float
    max_abs_change: float
    frobenius_change: float
    eigen_route_frobenius_change: float | None
    reason: str
    margin: float = 0.0
    score_schur: float | None = None
    score_eigen: float | None = None

    def to_dict(self) -> dict[str, object]:
        """JSON-safe: non-finite numbers become None."""
        return {
            k: (None if isinstance(v, float) and not np.isfinite(v) else v)
            for k, v in asdict(self).items()
        }


def eig_pairs(A: FloatArray) -> list[list[float]]:
    """Eigenvalues as [re, im] pairs, sorted by modulus (largest first), for JSON."""
    lam = np.linalg.eigvals(A) if A.size else np.zeros(0, complex)
    lam = lam[np.argsort(-np.abs(lam), kind="stable")]
    return [[float(z.real), float(z.imag)] for z in lam]


_MARGINS: tuple[float, ...] = (0.0, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3)


def _clip_values(lam: ComplexArray) -> ComplexArray:
    mag = np.abs(lam)
    clipped: ComplexArray = np.where(mag > 1.0, lam / np.where(mag > 0, mag, 1.0), lam)
    return clipped


def clip_eigen(A: FloatArray) -> tuple[FloatArray, float]:
    """The paper's route: V diag(clip(lambda)) V^-1. Returns (A_clipped, cond(V))."""
    lam, V = np.linalg.eig(A)
    cond = float(np.linalg.cond(V))
    if not np.isfinite(cond):
        return np.full_like(A, np.nan), float("inf")
    Ac = np.linalg.solve(V.T, (V * _clip_values(lam)).T).T
    return np.real_if_close(Ac, tol=1e6).real.astype(np.float64), cond


def clip_schur(A: FloatArray, radius: float = 1.0) -> FloatArray:
    """Clip in the real Schur basis (see module docstring) onto the circle of ``radius``."""
    T, Z = scipy.linalg.schur(A, output="real")
    T = T.copy()
    n = T.shape[0]
    i = 0
    while i < n:
        if i + 1 < n and T[i + 1, i] != 0.0:
            blk = T[i : i + 2, i : i + 2]
            r = float(np.sqrt(abs(np.linalg.det(blk))))  # |lambda|^2 = det for a conjugate pair
            if r > 1.0:
                # Only the block is scaled: the off-diagonal coupling T[i:i+2, i+2:] is kept,
                # so the other blocks (the other eigenvalues) are untouched.
                T[i : i + 2, i : i + 2] = blk * (radius / r)
            i += 2
        else:
            if abs(T[i, i]) > 1.0:
                T[i, i] = np.sign(T[i, i]) * radius
            i += 1
    clipped: FloatArray = Z @ T @ Z.T
    return clipped


def _schur_with_margin(A_s: FloatArray, s: FloatArray, tol: float) -> tuple[FloatArray, float]:
    """Schur-route clipping of the scaled matrix A_s = S^-1 A S, returned unscaled (S A_s S^-1).

    The margin (see :func:`spectral_clip`) is checked on the unscaled result, whose computed
    eigenvalues are what every user of the model will see.
    """
    out = A_s
    for m in _MARGINS:
        out = clip_schur(A_s, 1.0 - m) * s[:, None] * (1.0 / s)[None, :]
        if _radius(out) <= 1.0 + tol:
            return out, m
    return out, _MARGINS[-1]


def _schur_route(A: FloatArray, scale: FloatArray | None, tol: float
                 ) -> tuple[FloatArray, float]:
    """The Schur route in the coordinates equilibrated by ``scale`` (see :func:`spectral_clip`),
    with its margin."""
    s = np.ones(A.shape[0]) if scale is None else np.asarray(scale, dtype=np.float64)
    s = np.where(s > 0, s, 1.0)
    A_s = A * (1.0 / s)[:, None] * s[None, :]
    return _schur_with_margin(A_s, s, tol)


def _radius(M: FloatArray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M)))) if M.size else 0.0


def _choose_route(
    As: FloatArray, Ae: FloatArray | None, cond: float, f_schur: float, f_eigen: float,
    score: Callable[[FloatArray], float] | None, cond_limit: float,
) -> tuple[bool, str, tuple[float, float] | None]:
    """Whether to take the eigen route (``Ae``; None when it is not valid), why, and the two
    scores when ``score`` was given (see :func:`spectral_clip`)."""
    eigen_valid = Ae is not None
    scores: tuple[float, float] | None = None
    if score is not None:
        scores = (score(As), score(Ae) if Ae is not None else float("inf"))
        use_eigen = eigen_valid and scores[1] <= scores[0]
        why = (f"score on training data {scores[1]:.4g} (eigen) vs {scores[0]:.4g} (Schur)")
    else:
        use_eigen = eigen_valid and cond <= cond_limit and f_eigen <= 10.0 * max(f_schur, 1e-12)
        why = (f"Frobenius change {f_eigen:.3g} (eigen) vs {f_schur:.3g} (Schur), "
               f"cond(V) = {cond:.3g} (limit {cond_limit:.3g})")
    if not eigen_valid or (score is None and cond > cond_limit):
        # whether V^-1 came out invalid or merely huge depends on LAPACK's rounding
        why += "; the eigenbasis is defective or too ill-conditioned to clip through V"
    return use_eigen, why, scores


def spectral_clip(
    A: FloatArray,
    *,
    scale: FloatArray | None = None,
    score: Callable[[FloatArray], float] | None = None,
    cond_limit: float = 1e4,
    tol: float = 1e-9,
) -> tuple[FloatArray, ClipReport]:
    """Clip every eigenvalue of ``A`` with |lambda| > 1 onto the unit circle.

    Both routes are computed (see the module docstring). ``scale`` (one positive entry per
    lifted coordinate, e.g. each observable's RMS over the training data) makes the Schur
    route work in the equilibrated coordinates S^-1 A S (a similarity: same eigenvalues), so
    that its orthogonal basis does not favour observables that happen to be numerically large
    (x^3 of a 5 m position is 125).

    ``score`` (optional) rates a candidate matrix, lower is better; the fitting code passes the
    multi-step prediction error on (a sample of) the training windows, so the route that
    damages the model least is taken. Without it, the eigen route is used when cond(V) <=
    ``cond_limit`` and it changes A (Frobenius) by at most 10x the Schur route.

    Eigenvalues on the unit circle that belong to a (nearly) defective block cannot be computed
    to better than ~sqrt(eps) (a Jordan block at 1 reads as 1 +- 1e-8), so a clipped matrix
    may *measure* as slightly unstable; then the clipped eigenvalues (only those) are placed at
    1 - margin, the smallest margin in 1e-8..1e-3 that passes.

    Returns the clipped matrix (real, every computed |lambda| <= 1 + tol) and a report.
    """
    A = np.asarray(A, dtype=np.float64)
    lam = np.linalg.eigvals(A)
    rho = float(np.max(np.abs(lam))) if lam.size else 0.0
    n_out = int(np.sum(np.abs(lam) > 1.0))
    if n_out == 0:
        return A.copy(), ClipReport("none", 0, rho, rho, float("nan"), 0.0, 0.0, None,
                                    "spectral radius <= 1: nothing to clip")
    As, margin = _schur_route(A, scale, tol)
    Ae, cond = clip_eigen(A)
    eigen_valid = bool(np.all(np.isfinite(Ae))) and _radius(Ae) <= 1.0 + tol
    f_schur = float(np.linalg.norm(As - A))
    f_eigen = float(np.linalg.norm(Ae - A)) if eigen_valid else float("inf")
    use_eigen, why, scores = _choose_route(As, Ae if eigen_valid else None, cond, f_schur,
                                           f_eigen, score, cond_limit)
    out, route, margin = (Ae, "eigen", 0.0) if use_eigen else (As, "schur", margin)
    if not use_eigen and margin > 0:
        why += f"; clipped eigenvalues placed at radius 1 - {margin:g} (defective block)"
    return out, ClipReport(
        route=route,
        clipped=n_out,
        spectral_radius_before=rho,
        spectral_radius_after=_radius(out),
        eigvec_condition=cond,
        max_abs_change=float(np.max(np.abs(out - A))),
        frobenius_change=float(np.linalg.norm(out - A)),
        eigen_route_frobenius_change=f_eigen if eigen_valid else None,
        reason=f"{route} route: {why}",
        margin=margin,
        score_schur=scores[0] if scores else None,
        score_eigen=scores[1] if scores else None,
    )
