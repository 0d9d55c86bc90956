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

from dataclasses import asdict, dataclass

import numpy as np
import scipy.linalg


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

    def to_dict(self) -> dict[str, object]:
        """JSON-safe: non-finite numbers become None."""
        return {
            k: (None if isinstance(v, float) and not np.isfinite(v) else v)
            for k, v in asdict(self).items()
        }


def eig_pairs(A: np.ndarray) -> list[list[float]]:
    """Eigenvalues as [re, im] pairs, sorted by modulus (largest first), for JSON."""
    lam = np.linalg.eigvals(A) if A.size else np.zeros(0, complex)
    lam = lam[np.argsort(-np.abs(lam), kind="stable")]
    return [[float(z.real), float(z.imag)] for z in lam]


_MARGINS: tuple[float, ...] = (0.0, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3)


def _clip_values(lam: np.ndarray) -> np.ndarray:
    mag = np.abs(lam)
    return np.where(mag > 1.0, lam / np.where(mag > 0, mag, 1.0), lam)


def clip_eigen(A: np.ndarray) -> tuple[np.ndarray, float]:
    """The paper's route: V diag(clip(lambda)) V^-1. Returns (A_clipped, cond(V))."""
    lam, V = np.linalg.eig(A)
    cond = float(np.linalg.cond(V))
    if not np.isfinite(cond):
        return np.full_like(A, np.nan), float("inf")
    Ac = np.linalg.solve(V.T, (V * _clip_values(lam)).T).T
    return np.real_if_close(Ac, tol=1e6).real.astype(np.float64), cond


def clip_schur(A: np.ndarray, radius: float = 1.0) -> np.ndarray:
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
    return Z @ T @ Z.T


def spectral_clip(
    A: np.ndarray, *, cond_limit: float = 1e4, tol: float = 1e-9
) -> tuple[np.ndarray, ClipReport]:
    """Clip every eigenvalue of ``A`` with |lambda| > 1 onto the unit circle.

    Returns the clipped matrix (real, every |lambda| <= 1 + tol) and a report.
    """
    A = np.asarray(A, dtype=np.float64)
    lam = np.linalg.eigvals(A)
    rho = float(np.max(np.abs(lam))) if lam.size else 0.0
    n_out = int(np.sum(np.abs(lam) > 1.0))
    if n_out == 0:
        return A.copy(), ClipReport("none", 0, rho, rho, float("nan"), 0.0, 0.0, None,
                                    "spectral radius <= 1: nothing to clip")

    def radius(M: np.ndarray) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(M))))

    # Eigenvalues on the unit circle that belong to a (nearly) defective block cannot be
    # computed to better than ~sqrt(eps) (a Jordan block at 1 reads as 1 +- 1e-8), so a
    # clipped matrix may *measure* as slightly unstable. When that happens the clipped
    # eigenvalues (only those) are placed at 1 - margin, the smallest margin that passes.
    margin = 0.0
    As = A
    for m in _MARGINS:
        As = clip_schur(A, 1.0 - m)
        margin = m
        if radius(As) <= 1.0 + tol:
            break
    schur_change = float(np.linalg.norm(As - A))
    Ae, cond = clip_eigen(A)
    eigen_change = float(np.linalg.norm(Ae - A)) if np.all(np.isfinite(Ae)) else float("inf")
    eigen_ok = (
        np.isfinite(eigen_change)
        and cond <= cond_limit
        and eigen_change <= 10.0 * max(schur_change, 1e-12)
        and radius(Ae) <= 1.0 + tol
    )
    if eigen_ok:
        out, route, margin = Ae, "eigen", 0.0
        reason = f"eigenbasis well conditioned (cond(V) = {cond:.3g} <= {cond_limit:.3g})"
    else:
        out, route = As, "schur"
        if cond > cond_limit or not np.isfinite(eigen_change):
            reason = (
                f"eigenbasis ill-conditioned or defective (cond(V) = {cond:.3g}); clipping "
                f"through V would change A by {eigen_change:.3g} (Frobenius) against "
                f"{schur_change:.3g} in the real Schur basis"
            )
        else:
            reason = "the eigen route changed A much more than the Schur route, or left it unstable"
        if margin > 0:
            reason += f"; clipped eigenvalues placed at radius 1 - {margin:g} (defective block)"
    rho_after = radius(out)
    return out, ClipReport(
        route=route,
        clipped=n_out,
        spectral_radius_before=rho,
        spectral_radius_after=rho_after,
        eigvec_condition=cond,
        max_abs_change=float(np.max(np.abs(out - A))),
        frobenius_change=float(np.linalg.norm(out - A)),
        eigen_route_frobenius_change=eigen_change if np.isfinite(eigen_change) else None,
        reason=reason,
        margin=margin,
    )
