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
