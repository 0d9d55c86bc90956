"""Streaming EDMD with control (paper section III, equation (1)).

With the joint observable psi_t = [phi(x_t); u_t] in R^(p+m), the paper minimises

    J(K) = sum_t || [phi(x_{t+1}); u_{t+1}] - K psi_t ||^2

whose closed-form solution is K = X Y^+ with

    X = 1/(T-1) sum_t [phi(x_{t+1}); u_{t+1}] (outer) psi_t,
    Y = 1/(T-1) sum_t psi_t (outer) psi_t.

Only the state rows of K are kept, [A B] = K[:p], so only the state rows of X are accumulated:
X_p = 1/(T-1) sum_t phi(x_{t+1}) psi_t^T. The sums are accumulated chunk by chunk (memory does
not grow with the data) and two accumulators over disjoint data merge by adding their sums.
Any target that is linear in the data (e.g. the SE(2) model's displacement readout) can be
accumulated the same way, so one pass over the data serves several regressions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg.blas

from service.arrays import FloatArray, IndexArray
from service.errors import FitError
from service.koopman.observables import subset_indices


@dataclass
class GramAccumulator:
    """Running sums G = sum psi psi^T and H = sum target psi^T over transitions."""

    n_features: int
    n_targets: int
    G: FloatArray = field(init=False)
    H: FloatArray = field(init=False)
    count: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self.G = np.zeros((self.n_features, self.n_features))
        self.H = np.zeros((self.n_targets, self.n_features))

    def update_t(self, psi_t: FloatArray, target_t: FloatArray) -> None:
        """Feature-major :meth:`update`: ``psi_t`` (n_features, N), ``target_t`` (n_targets, N)."""
        if psi_t.shape[1] != target_t.shape[1]:
            raise ValueError("psi and target must have the same number of samples")
        if psi_t.shape[1] == 0:
            return
        # Y's sum is symmetric: BLAS syrk does half the work of a general product. psi_t is
        # C-ordered (features, N), i.e. a Fortran-ordered (N, features) matrix for BLAS.
        g = scipy.linalg.blas.dsyrk(1.0, psi_t.T, trans=1, lower=0)
        self.G += np.triu(g) + np.triu(g, 1).T
        self.H += target_t @ psi_t.T
        self.count += int(psi_t.shape[1])

    def update_windows(self, F: FloatArray, L: int) -> None:
        """Add the transitions inside windows of ``L`` consecutive columns of ``F``.

        ``F`` (n_features, w L) is feature-major, window after window; column k of a window
        holds psi_k = [phi(x_k); u_k], and the targets are the next column's first
        ``n_targets`` rows, phi(x_{k+1}). The last column of each window has no successor:
        its command rows must be zero (it then adds nothing to the command part of the sums).

        The sums are formed over the transitions themselves, from compacted copies of the
        regressor and target columns. Not as the whole buffer's products minus the terms that
        belong to no transition (G = F F^T - F_last F_last^T, the copy-free form this replaced):
        that subtraction cancels catastrophically where a feature is large at the windows' last
        steps and small elsewhere, and with 2-state windows (half the columns subtracted) it
        made diagonal entries of G negative; the demo's Koopman PA (w=2) then came out with
        spectral radius 5728 before clipping and 4x the position error (issue 13 part D: rmse_pos
        0.088 against 0.027 m on the demo's data), and its episodes touched the walls.
        """
        f, N = F.shape
        if f != self.n_features or N % L:
            raise ValueError("F must be (n_features, w * L)")
        if N == 0 or L < 2:
            return
        p = self.n_targets
        win = F.reshape(f, N // L, L)
        psi = win[:, :, :-1].reshape(f, -1)  # copies: the regressors of every transition
        target = win[:p, :, 1:].reshape(p, -1)
        # numpy runs A @ A.T as BLAS syrk and fills in the other triangle itself.
        self.G += psi @ psi.T
        self.H += target @ psi.T
        self.count += (N // L) * (L - 1)

    def update(self, psi: FloatArray, target: FloatArray) -> None:
        """Add transitions: ``psi`` (N, n_features) regressors, ``target`` (N, n_targets)."""
        if psi.shape[0] != target.shape[0]:
            raise ValueError("psi and target must have the same number of rows")
        if psi.shape[0] == 0:
            return
        # psi.T @ psi goes to BLAS syrk/gemm: the only O(N p^2) work of the whole fit.
        self.G += psi.T @ psi
        self.H += target.T @ psi
        self.count += int(psi.shape[0])

    def merge(self, other: GramAccumulator) -> GramAccumulator:
        """Sums over the union of both data sets (the accumulators must have equal shapes)."""
        if (self.n_features, self.n_targets) != (other.n_features, other.n_targets):
            raise ValueError("cannot merge accumulators of different shapes")
        out = GramAccumulator(self.n_features, self.n_targets)
        out.G = self.G + other.G
        out.H = self.H + other.H
        out.count = self.count + other.count
        return out

    def solve(
        self,
        *,
        ridge: float = 0.0,
        features: IndexArray | None = None,
        targets: IndexArray | None = None,
        rcond: float = 1e-15,
    ) -> FloatArray:
        """K = X Y^+ restricted to a subset of features (columns) and targets (rows).

        Because X and Y are sums, any sub-dictionary's regression is a sub-block of the same
        sums; a sweep over liftings therefore needs one pass over the data.

        The columns are equilibrated first, D = diag(Y)^(-1/2), and the pseudo-inverse is taken
        of D Y D (+ ridge * I): this leaves the exact least-squares solution unchanged but keeps
        polynomial features of very different scales from losing digits. ``ridge`` is thus a
        scale-free Tikhonov term, penalising ridge * sum_ij Y_jj K_ij^2.
        The pseudo-inverse (SVD, relative cutoff ``rcond``) gives the minimum-norm solution when
        Y is rank-deficient, as it is with phase augmentation: sin^2 + cos^2 of the phase equals
        the constant observable.
        """
        if self.count == 0:
            raise FitError("no transitions to fit")
        fidx = np.arange(self.n_features) if features is None else np.asarray(features)
        tidx = np.arange(self.n_targets) if targets is None else np.asarray(targets)
        Y = self.G[np.ix_(fidx, fidx)] / self.count
        X = self.H[np.ix_(tidx, fidx)] / self.count
        if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(X))):
            raise FitError("the lifted data contain non-finite values (inputs too large?)")
        d = np.sqrt(np.diag(Y))
        # A feature that is identically zero carries no information: leave it out of the scaling.
        d = np.where(d > 0, d, 1.0)
        Ys = Y / np.outer(d, d)
        if ridge > 0:
            Ys = Ys + ridge * np.eye(Ys.shape[0])
        Ks = (X / d) @ np.linalg.pinv(Ys, rcond=rcond, hermitian=True)
        K: FloatArray = Ks / d
        if not np.all(np.isfinite(K)):
            raise FitError("the least-squares solution is not finite")
        return K


class NamedSums:
    """EDMD sums over a dictionary, solvable for any named subset of features and targets."""

    def __init__(self, acc: GramAccumulator, features: list[str], targets: list[str]) -> None:
        self.acc = acc
        self.features = features
        self.targets = targets

    def rms(self, features: Sequence[str]) -> FloatArray:
        """Root mean square of each named feature over the data (sqrt of diag Y)."""
        idx = subset_indices(self.features, features)
        rms: FloatArray = np.sqrt(np.diag(self.acc.G)[idx] / max(self.acc.count, 1))
        return rms

    def solve(self, features: Sequence[str], targets: Sequence[str], ridge: float) -> FloatArray:
        return self.acc.solve(
            ridge=ridge,
            features=subset_indices(self.features, features),
            targets=subset_indices(self.targets, targets),
        )
