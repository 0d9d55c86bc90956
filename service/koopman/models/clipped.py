"""What the lifted-linear kinds and the SE(2) kind share: a lifted state that evolves linearly,
z_{t+1} = A z_t + B u_t, with A spectrally clipped at fit time when the spec asks for it
(:mod:`service.koopman.clipping`), and A's eigenvalues before and after reported.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from service.arrays import FloatArray
from service.koopman.clipping import eig_pairs, spectral_clip
from service.koopman.models.base import N_COMMANDS, DynamicsModel, Score, SumsModel
from service.koopman.spec import ModelSpec

#: (readout, horizon) pairs whose :meth:`ClippedStateModel.affine_chain` a model keeps
AFFINE_CHAIN_CACHE = 16


def clip_state_matrix(
    spec: ModelSpec,
    A_raw: FloatArray,
    *,
    scale: FloatArray | None,
    score: Score | None,
    candidate: Callable[[FloatArray], DynamicsModel],
) -> tuple[FloatArray, dict[str, Any] | None]:
    """(A, clipping report) of the regression's A_raw: clipped when ``spec`` asks for it.

    ``scale`` and ``score`` go to :func:`spectral_clip`; ``score`` rates the model that
    ``candidate(A_clipped)`` builds (lower is better).
    """
    if not spec.spectral_clipping:
        return A_raw, None
    rate = None if score is None else (lambda Ac: score(candidate(Ac)))
    A, report = spectral_clip(A_raw, scale=scale, score=rate)
    return A, report.to_dict()


class ClippedStateModel(SumsModel):
    """A kind with the state matrices A (clipped), B and A_raw (as regressed)."""

    A: FloatArray
    B: FloatArray
    A_raw: FloatArray
    clip: dict[str, Any] | None

    def _set_state_matrices(self, A: FloatArray, B: FloatArray, A_raw: FloatArray | None,
                            clip: dict[str, Any] | None) -> None:
        self.A = np.asarray(A, dtype=np.float64)
        self.B = np.asarray(B, dtype=np.float64)
        self.A_raw = self.A if A_raw is None else np.asarray(A_raw, dtype=np.float64)
        self.clip = clip

    def affine_chain(self, readout: str, E: FloatArray | Callable[[], FloatArray], horizon: int
                     ) -> tuple[FloatArray, FloatArray]:
        """(T (H + 1, r, p), G (H, r, 3H)) for the readout y_k = E z_k of
        z_k = A^k z_0 + sum_{j<k} A^{k-1-j} B u_j: T_k = E A^k and
        G[k-1, :, 3j:3j+3] = E A^{k-1-j} B (j < k), so [y_1..y_H] = T[1:] z_0 + G U.

        Independent of z_0 and U, so computed once per (readout, horizon) and kept on the model
        (issue 16: the MPC needs it at every solve; at most :data:`AFFINE_CHAIN_CACHE` of them,
        oldest dropped first); the arrays are read-only. The cache is
        keyed by the identity of A and B as well, so replacing them invalidates it. ``E`` may be
        a function that builds it, called on a miss only (a selector eye(p)[:r] per solve cost
        more than the cached lookup)."""
        key = (readout, int(horizon))
        cache: dict[tuple[str, int], tuple[Any, Any, FloatArray, FloatArray]] = \
            self.__dict__.setdefault("_affine_chains", {})
        hit = cache.get(key)
        if hit is not None and hit[0] is self.A and hit[1] is self.B:
            return hit[2], hit[3]
        H = int(horizon)
        # T_m = E A^m, by repeated right-multiplication (no matrix powers)
        T = [np.asarray(E() if callable(E) else E, dtype=np.float64)]
        for _ in range(H):
            T.append(T[-1] @ self.A)
        Ts = np.stack(T)
        TB = Ts[:H] @ self.B  # (H, r, 3): E A^m B
        G = np.zeros((H, Ts.shape[1], N_COMMANDS * H))
        for k in range(1, H + 1):
            for j in range(k):
                G[k - 1, :, N_COMMANDS * j: N_COMMANDS * (j + 1)] = TB[k - 1 - j]
        Ts.flags.writeable = False
        G.flags.writeable = False
        while len(cache) >= AFFINE_CHAIN_CACHE:  # bounded: horizons are request fields
            cache.pop(next(iter(cache)))
        cache[key] = (self.A, self.B, Ts, G)
        return Ts, G

    @property
    def lift_dim(self) -> int | None:
        return int(self.A.shape[0]) + N_COMMANDS

    def extra(self) -> dict[str, Any]:
        return {"clipping": self.clip}

    def _matrix_info(self, feature_names: list[str], **readout: FloatArray) -> dict[str, Any]:
        """:meth:`info` of the kind: A, B, the ``readout`` matrices, eigenvalues, clipping."""
        return {
            "state_dim": self.state_dim,
            "lift_dim": self.lift_dim,
            "feature_names": feature_names,
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            **{name: m.tolist() for name, m in readout.items()},
            "eigenvalues": {"before": eig_pairs(self.A_raw), "after": eig_pairs(self.A)},
            "clipping": self.clip,
        }
