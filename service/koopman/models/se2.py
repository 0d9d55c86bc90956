"""SE(2)-structured Koopman model: heading-independent lifting, exact planar kinematics.

Beyond the paper (see docs/models.md). The paper's dictionary has no cos(yaw) * v
terms, so no linear map in its lifted space can rotate body-frame velocity into the window
frame. Here only the heading-independent part of the state is lifted,

    h_t = [vx, vy, wz(, sin 2 pi c, cos 2 pi c)],   z_t = phi(h_t),

and evolved linearly, z_{t+1} = A z_t + B u_t. The step's displacement in the body frame of its
start is read out linearly, d_t = [dx, dy, dyaw] = C z_t + D u_t, and the pose is composed
exactly:

    p_{t+1} = p_t + R(yaw_t) [dx, dy],   yaw_{t+1} = yaw_t + dyaw.

Everything except R(yaw) is linear and fitted in closed form from one set of EDMD sums (family
``"se2"``: features [z_k; u_k], targets [z_{k+1}; d_k]), and the model is equivariant to where
the robot stands and which way it faces. For the MPC the composition is differentiated in
forward mode (:meth:`SE2KoopmanModel.linearize`, an exact Jacobian, no finite differences).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, ClassVar

import numpy as np

from service.arrays import FloatArray
from service.koopman.dataset import WindowSet
from service.koopman.edmd import GramAccumulator, NamedSums
from service.koopman.frames import rotate, rotate_sx
from service.koopman.models.base import (
    COMMAND_NAMES,
    N_COMMANDS,
    DynamicsModel,
    LocalLinearizer,
    Progress,
    Score,
    phase_tag,
)
from service.koopman.models.clipped import ClippedStateModel, clip_state_matrix
from service.koopman.models.lifted import dictionary_label
from service.koopman.observables import Lifting, paper_lifting
from service.koopman.spec import ModelSpec
from service.koopman.trajectory import model_state_dim

HEADING_FREE_NAMES: tuple[str, ...] = ("vx", "vy", "wz", "sin_phase", "cos_phase")
DISPLACEMENT_NAMES: tuple[str, ...] = ("dx", "dy", "dyaw")


def heading_free_dim(phase: bool) -> int:
    """Entries of h = [vx, vy, wz(, sin 2 pi c, cos 2 pi c)]: the state without the pose."""
    return model_state_dim(phase) - 3


def body_displacement(x: FloatArray) -> FloatArray:
    """d_t = [R(-yaw_t) (p_{t+1} - p_t), yaw_{t+1} - yaw_t] for states x (..., L, >=3)."""
    dp = x[..., 1:, :2] - x[..., :-1, :2]
    yaw = x[..., :-1, 2]
    dx, dy = rotate(dp[..., 0], dp[..., 1], -yaw)
    return np.stack([dx, dy, x[..., 1:, 2] - x[..., :-1, 2]], axis=-1)


class SE2KoopmanModel(ClippedStateModel):
    kind = "se2_koopman"
    sums_family: ClassVar[str] = "se2"

    def __init__(
        self,
        spec: ModelSpec,
        dt: float,
        A: FloatArray,
        B: FloatArray,
        C: FloatArray,
        D: FloatArray,
        A_raw: FloatArray | None = None,
        clip: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(spec, dt)
        self.lifting = self.fit_lifting(spec)
        self._set_state_matrices(A, B, A_raw, clip)
        self.C, self.D = (np.asarray(m, dtype=np.float64) for m in (C, D))

    # ------------------------------------------------------------ the spec

    @classmethod
    def fit_lifting(cls, spec: ModelSpec) -> Lifting:
        """The dictionary of section V-C, on h only."""
        return paper_lifting(spec.poly_degree, spec.cross, spec.trig)

    @classmethod
    def lift_dim_for(cls, spec: ModelSpec) -> int | None:
        h = heading_free_dim(cls.uses_phase_for(spec))
        return cls.fit_lifting(spec).dim(h) + N_COMMANDS

    @classmethod
    def label(cls, spec: ModelSpec) -> str:
        return f"SE2-Koopman-{phase_tag(cls.uses_phase_for(spec))} ({dictionary_label(spec)})"

    # ------------------------------------------------------------ fitting

    @classmethod
    def statistics(cls, lifting: Lifting, phase: bool, ws: WindowSet,
                   progress: Progress) -> NamedSums:
        h = heading_free_dim(phase)
        names = lifting.feature_names(HEADING_FREE_NAMES[:h])
        acc = accumulate_se2(lifting, h, ws.iter_chunks_reporting(progress))
        return NamedSums(acc, [*names, *COMMAND_NAMES], [*names, *DISPLACEMENT_NAMES])

    @classmethod
    def from_statistics(cls, spec: ModelSpec, dt: float, sums: NamedSums,
                        score: Score | None) -> DynamicsModel:
        h = heading_free_dim(cls.uses_phase_for(spec))
        names = cls.fit_lifting(spec).feature_names(HEADING_FREE_NAMES[:h])
        feats = [*names, *COMMAND_NAMES]
        K_z = sums.solve(feats, names, spec.ridge)
        K_d = sums.solve(feats, list(DISPLACEMENT_NAMES), spec.ridge)
        return finish_se2(spec, dt, K_z, K_d, scale=sums.rms(names), score=score)

    # ------------------------------------------------------------ prediction

    @property
    def h_dim(self) -> int:
        return heading_free_dim(self.uses_phase)

    def lift(self, x: FloatArray) -> FloatArray:
        return self.lifting.transform(x[:, 3 : 3 + self.h_dim])

    def rollout(self, x0: FloatArray, U: FloatArray) -> FloatArray:
        x0, U = self._check_inputs(x0, U)
        z = self.lift(x0)
        pose = x0[:, :3].copy()
        out = np.empty((x0.shape[0], U.shape[1] + 1, self.state_dim))
        out[:, 0] = x0
        At, Bt, Ct, Dt = self.A.T, self.B.T, self.C.T, self.D.T
        h = self.h_dim
        for k in range(U.shape[1]):
            u = U[:, k]
            d = z @ Ct + u @ Dt
            ddx, ddy = rotate(d[:, 0], d[:, 1], pose[:, 2])
            pose[:, 0] += ddx
            pose[:, 1] += ddy
            pose[:, 2] += d[:, 2]
            z = z @ At + u @ Bt
            out[:, k + 1, :3] = pose
            out[:, k + 1, 3:] = z[:, :h]
        return out

    def linearize(self, x0: FloatArray, U: FloatArray) -> tuple[FloatArray, FloatArray]:
        """z_{k+1} = A z_k + B u_k, d_k = C z_k + D u_k, p_{k+1} = p_k + R(yaw_k) d_k[:2],
        differentiated along the recursion (forward mode; see :class:`SE2Linearizer`)."""
        U = np.asarray(U, dtype=np.float64)
        return self.local_linearizer(x0, U.shape[0]).linearize(U)

    def predict_local(self, x0: FloatArray, U: FloatArray) -> FloatArray:
        U = np.asarray(U, dtype=np.float64)
        return self.local_linearizer(x0, U.shape[0]).predict(U)

    def local_linearizer(self, x0: FloatArray, horizon: int) -> SE2Linearizer:
        return SE2Linearizer(self, x0, horizon)

    def displacement_chain(self, horizon: int) -> tuple[FloatArray, ...]:
        """What :class:`SE2Linearizer` needs that does not depend on x0, per horizon H:
        (T_C (H + 1, 3, p) = C A^k, T_v (H + 1, 3, p) = A^k rows 0..2, G_d (H, 3, 3H),
        G_v (H, 3, 3H), dyaw before step k (H, 3H), dyaw after it (H, 3H)); cached with the
        chains it is built from (:meth:`affine_chain`), read-only."""
        H = int(horizon)
        cache: dict[int, tuple[Any, tuple[FloatArray, ...]]] = \
            self.__dict__.setdefault("_displacement_chains", {})
        Tc, Gc = self.affine_chain("se2_displacement", self.C, H)  # C z_k, k = 1..H
        hit = cache.get(H)
        if hit is not None and hit[0] is Gc:
            return hit[1]
        Tv, Gv = self.affine_chain("se2_velocity", np.eye(self.A.shape[0])[:3], H)
        N = 3 * H
        # d_k uses z_k for k = 0..H-1: the chain shifted by one step, plus D u_k
        Gd = np.zeros((H, 3, N))
        Gd[1:] = Gc[: H - 1]
        for k in range(H):
            Gd[k, :, 3 * k: 3 * k + 3] += self.D
        before = np.zeros((H, N))  # sum_{j<k} Gd[j, 2]
        before[1:] = np.cumsum(Gd[:-1, 2], axis=0)
        after = np.cumsum(Gd[:, 2], axis=0)
        for a in (Gd, before, after):
            a.flags.writeable = False
        out = (Tc, Tv, Gd, Gv, before, after)
        while len(cache) >= 16:
            cache.pop(next(iter(cache)))
        cache[H] = (Gc, out)
        return out

    def casadi_initial(self, x0: FloatArray) -> FloatArray:
        """S = [pose; z], the pose starting at the local origin."""
        return np.concatenate([np.zeros(3), self.lift(np.asarray(x0, dtype=np.float64)[None])[0]])

    def casadi_step(self, s: Any, u: Any) -> Any:
        import casadi as ca  # optional: only the NLP path needs it

        pose, z = s[:3], s[3:]
        d = ca.mtimes(ca.DM(self.C), z) + ca.mtimes(ca.DM(self.D), u)
        xy = pose[:2] + rotate_sx(pose[2], d[:2])
        return ca.vertcat(xy, pose[2] + d[2], ca.mtimes(ca.DM(self.A), z)
                          + ca.mtimes(ca.DM(self.B), u))

    # ------------------------------------------------------------ (de)serialisation

    def params(self) -> dict[str, FloatArray]:
        return {"A": self.A, "B": self.B, "C": self.C, "D": self.D, "A_raw": self.A_raw}

    @classmethod
    def from_params(
        cls, spec: ModelSpec, dt: float, params: dict[str, FloatArray], extra: dict[str, Any]
    ) -> DynamicsModel:
        return cls(spec, dt, params["A"], params["B"], params["C"], params["D"],
                   params.get("A_raw"), extra.get("clipping"))

    def info(self) -> dict[str, Any]:
        names = self.lifting.feature_names(HEADING_FREE_NAMES[: self.h_dim])
        return self._matrix_info(names, C=self.C, D=self.D)


class SE2Linearizer(LocalLinearizer):
    """The SE(2) model's prediction from one x0, vectorised over the horizon (issue 16).

    z is linear, so the displacements are affine in the commands, d = c_d + G_d U, with
    c_d[k] = C A^k z_0 and G_d[k] = [C A^{k-1-j} B]_{j<k} + D at block k (the chain is cached on
    the model per horizon, z_0 is lifted once here). Only the pose is nonlinear:

        yaw_k = sum_{j<k} d_j[2],   p_{k+1} = sum_{j<=k} R(yaw_j) d_j[:2],

    and its Jacobian is the same sums of R(yaw_j) dd_j[:2] + (dR(yaw_j) d_j[:2]) dyaw_j^T
    (cumulative sums over k, in the order the step-by-step recursion adds them).
    """

    def __init__(self, model: SE2KoopmanModel, x0: FloatArray, horizon: int) -> None:
        super().__init__(model, x0, horizon)
        H = self.H
        z0 = model.lift(self.x0[None])[0]
        Tc, Tv, self.Gd, self.Gv, self.dyaw_before, self.dyaw_after = \
            model.displacement_chain(H)
        self.cd = Tc[:H] @ z0  # (H, 3) C A^k z0
        self.cv = Tv[1:] @ z0  # (H, 3) velocities z_{k+1}[:3]

    def _poses(self, U: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray,
                                               FloatArray]:
        u = np.asarray(U, dtype=np.float64).reshape(-1)
        d = self.cd + self.Gd @ u  # (H, 3)
        yaw_after = np.cumsum(d[:, 2])
        # filled in place rather than by np.concatenate / np.stack (the same numbers; this
        # runs 3-6 times per MPC solve, where the wrappers cost more than the arithmetic)
        yaw_before = np.empty(self.H)
        yaw_before[0] = 0.0
        yaw_before[1:] = yaw_after[:-1]
        c, s = np.cos(yaw_before), np.sin(yaw_before)
        inc = np.empty((self.H, 2))
        inc[:, 0] = c * d[:, 0] - s * d[:, 1]
        inc[:, 1] = s * d[:, 0] + c * d[:, 1]
        X = np.empty((self.H, 6))
        X[:, :2] = np.cumsum(inc, axis=0)
        X[:, 2] = yaw_after
        X[:, 3:] = self.cv + self.Gv @ u
        return X, d, c, s, u

    def predict(self, U: FloatArray) -> FloatArray:
        return self._poses(U)[0]

    def linearize(self, U: FloatArray) -> tuple[FloatArray, FloatArray]:
        X, d, c, s, _ = self._poses(U)
        Gd = self.Gd
        # R(yaw_k) dd_k[:2] + dR(yaw_k) d_k[:2] dyaw_k, dR = [[-s, -c], [c, -s]]
        rdx = -s * d[:, 0] - c * d[:, 1]
        rdy = c * d[:, 0] - s * d[:, 1]
        dinc_x = (c[:, None] * Gd[:, 0] - s[:, None] * Gd[:, 1]) + rdx[:, None] * self.dyaw_before
        dinc_y = (s[:, None] * Gd[:, 0] + c[:, None] * Gd[:, 1]) + rdy[:, None] * self.dyaw_before
        J = np.empty((self.H, 6, Gd.shape[2]))
        J[:, 0] = np.cumsum(dinc_x, axis=0)
        J[:, 1] = np.cumsum(dinc_y, axis=0)
        J[:, 2] = self.dyaw_after
        J[:, 3:] = self.Gv
        return X, J


def accumulate_se2(
    lifting: Lifting, h_dim: int, chunks: Iterable[tuple[FloatArray, FloatArray]],
    acc: GramAccumulator | None = None,
) -> GramAccumulator:
    """Sums over transitions: features [z_k; u_k], targets [z_{k+1}; d_k]."""
    q = lifting.dim(h_dim)
    acc = acc or GramAccumulator(q + 3, q + 3)
    for x, u in chunks:
        w, L = x.shape[:2]
        ht = np.ascontiguousarray(np.moveaxis(x[:, :, 3 : 3 + h_dim], 2, 0)).reshape(h_dim, -1)
        z = lifting.transform_t(ht).reshape(q, w, L)
        psi = np.empty((q + 3, w, L - 1))
        psi[:q] = z[:, :, :-1]
        psi[q:] = np.moveaxis(u, 2, 0)
        target = np.empty((q + 3, w, L - 1))
        target[:q] = z[:, :, 1:]
        target[q:] = np.moveaxis(body_displacement(x), 2, 0)
        acc.update_t(psi.reshape(q + 3, -1), target.reshape(q + 3, -1))
    return acc


def finish_se2(
    spec: ModelSpec,
    dt: float,
    K_z: FloatArray,
    K_d: FloatArray,
    scale: FloatArray | None = None,
    score: Score | None = None,
) -> SE2KoopmanModel:
    """Split the regressions [A B] (z rows) and [C D] (displacement rows); clip A if asked."""
    q = K_z.shape[0]
    A_raw, B = K_z[:, :q], K_z[:, q:]
    C, D = K_d[:, :q], K_d[:, q:]
    A, clip = clip_state_matrix(spec, A_raw, scale=scale, score=score,
                                candidate=lambda Ac: SE2KoopmanModel(spec, dt, Ac, B, C, D))
    return SE2KoopmanModel(spec, dt, A, B, C, D, A_raw, clip)
