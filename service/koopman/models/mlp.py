"""MLP baseline (paper sections IV-A and V-D): x_{t+1} = f_MLP(x_t, u_t).

Two hidden layers [32, 32] with ReLU, trained for 400 epochs on the L2 loss, as in the paper.
Two standard choices that do not change the function class: inputs are standardised, and the
network outputs the standardised increment x_{t+1} - x_t. Training uses torch (imported only
here, inside fit workers); prediction is plain numpy so the service never loads torch to serve.
Training uses at most ``spec.max_train_samples`` transitions (drawn uniformly with the fit's
seed) so that 400 epochs stay in the minutes on a CPU.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from service.arrays import FloatArray
from service.errors import FitError
from service.koopman.dataset import WindowSet
from service.koopman.models.base import DynamicsModel, Progress, Score, phase_tag
from service.koopman.spec import ModelSpec


class MLPModel(DynamicsModel):
    kind = "mlp"
    nlp_only = True

    def __init__(self, spec: ModelSpec, dt: float, params: dict[str, FloatArray]) -> None:
        super().__init__(spec, dt)
        self._params = {k: np.asarray(v, dtype=np.float64) for k, v in params.items()}
        self.n_layers = sum(1 for k in self._params if k.startswith("W"))

    @classmethod
    def label(cls, spec: ModelSpec) -> str:
        return f"MLP-{phase_tag(cls.uses_phase_for(spec))}"

    @classmethod
    def fit(cls, spec: ModelSpec, train: WindowSet, *, seed: int, progress: Progress,
            score: Score | None) -> DynamicsModel:
        """Adam on the transitions of ``train`` (a uniform sample of at most
        ``spec.max_train_samples``, drawn chunk by chunk with ``seed``)."""
        n = cls.state_dim_for(spec)
        keep = min(1.0, spec.max_train_samples / max(train.transitions, 1))
        rng = np.random.default_rng(seed)
        xs, us, ys = [], [], []
        for x, u in train.iter_chunks(2048):
            x0 = x[:, :-1, :n].reshape(-1, n)
            x1 = x[:, 1:, :n].reshape(-1, n)
            uu = u.reshape(-1, 3)
            m = rng.random(x0.shape[0]) < keep if keep < 1.0 else slice(None)
            xs.append(x0[m])
            us.append(uu[m])
            ys.append(x1[m])
        return train_mlp(
            spec, train.dt, np.concatenate(xs), np.concatenate(us), np.concatenate(ys),
            seed=seed, progress=progress,
        )

    def _forward(self, xu: FloatArray) -> FloatArray:
        p = self._params
        h = (xu - p["in_mean"]) / p["in_std"]
        for i in range(self.n_layers):
            h = h @ p[f"W{i}"].T + p[f"b{i}"]
            if i < self.n_layers - 1:
                h = np.maximum(h, 0.0)
        return h * p["out_std"] + p["out_mean"]

    def rollout(self, x0: FloatArray, U: FloatArray) -> FloatArray:
        x0, U = self._check_inputs(x0, U)
        out = np.empty((x0.shape[0], U.shape[1] + 1, self.state_dim))
        out[:, 0] = x = x0
        for k in range(U.shape[1]):
            x = x + self._forward(np.hstack([x, U[:, k]]))
            out[:, k + 1] = x
        return out

    def casadi_step(self, s: Any, u: Any) -> Any:
        """s + MLP(s, u) written out with the network's numpy weights (ReLU as fmax(., 0)):
        the same network as :meth:`_forward`."""
        import casadi as ca  # optional: only the NLP path needs it

        p = self._params
        h = (ca.vertcat(s, u) - ca.DM(p["in_mean"])) / ca.DM(p["in_std"])
        for i in range(self.n_layers):
            h = ca.mtimes(ca.DM(p[f"W{i}"]), h) + ca.DM(p[f"b{i}"])
            if i < self.n_layers - 1:
                h = ca.fmax(h, 0)
        return s + h * ca.DM(p["out_std"]) + ca.DM(p["out_mean"])

    def params(self) -> dict[str, FloatArray]:
        return dict(self._params)

    @classmethod
    def from_params(
        cls, spec: ModelSpec, dt: float, params: dict[str, FloatArray], extra: dict[str, Any]
    ) -> DynamicsModel:
        return cls(spec, dt, params)


def parameter_count(spec: ModelSpec, inputs: int, outputs: int) -> int:
    """Weights and biases of the network ``inputs -> *spec.hidden -> outputs``."""
    sizes = [inputs, *spec.hidden, outputs]
    return sum((a + 1) * b for a, b in itertools.pairwise(sizes))


def _network(sizes: list[int]) -> Any:
    """Linear layers of ``sizes`` with ReLU between them, in double precision (torch)."""
    import torch

    layers: list[torch.nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(torch.nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(torch.nn.ReLU())
    return torch.nn.Sequential(*layers).double()


def _adam(net: Any, X: Any, Yt: Any, spec: ModelSpec, seed: int,
          progress: Progress | None) -> Any:
    """``spec.epochs`` epochs of Adam on mini-batches of the mean squared error; returns the
    last batch's loss (a torch scalar)."""
    import torch

    opt = torch.optim.Adam(net.parameters(), lr=spec.learning_rate)
    n = X.shape[0]
    gen = torch.Generator().manual_seed(seed)
    with torch.set_grad_enabled(True):
        for epoch in range(spec.epochs):
            perm = torch.randperm(n, generator=gen)
            for b in range(0, n, spec.batch_size):
                idx = perm[b : b + spec.batch_size]
                opt.zero_grad()
                loss = torch.mean((net(X[idx]) - Yt[idx]) ** 2)
                loss.backward()  # type: ignore[no-untyped-call]  # torch leaves it unannotated
                opt.step()
            if progress is not None and (epoch % 10 == 0 or epoch == spec.epochs - 1):
                progress((epoch + 1) / spec.epochs, f"MLP epoch {epoch + 1}/{spec.epochs}")
    return loss


def train_mlp(
    spec: ModelSpec,
    dt: float,
    x: FloatArray,
    u: FloatArray,
    x_next: FloatArray,
    *,
    seed: int = 0,
    progress: Progress | None = None,
) -> MLPModel:
    """Fit the MLP with Adam on min ||x_{t+1} - f(x_t, u_t)||^2 (mini-batches)."""
    try:
        import torch
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise FitError("the MLP baseline needs torch (pip install 'koopnav[mlp]')") from exc

    rng = np.random.default_rng(seed)
    if x.shape[0] > spec.max_train_samples:
        keep = rng.choice(x.shape[0], spec.max_train_samples, replace=False)
        x, u, x_next = x[keep], u[keep], x_next[keep]
    xu = np.hstack([x, u])
    dx = x_next - x
    in_mean, in_std = xu.mean(0), xu.std(0) + 1e-8
    out_mean, out_std = dx.mean(0), dx.std(0) + 1e-8

    # One thread: fit workers already run in parallel processes on a small machine.
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    net = _network([xu.shape[1], *spec.hidden, dx.shape[1]])
    X = torch.from_numpy((xu - in_mean) / in_std)
    Yt = torch.from_numpy((dx - out_mean) / out_std)
    loss = _adam(net, X, Yt, spec, seed, progress)
    if not torch.isfinite(loss):
        raise FitError("MLP training diverged (non-finite loss)")
    params: dict[str, FloatArray] = {
        "in_mean": in_mean, "in_std": in_std, "out_mean": out_mean, "out_std": out_std,
    }
    linear = [m for m in net if isinstance(m, torch.nn.Linear)]
    for i, m in enumerate(linear):
        params[f"W{i}"] = m.weight.detach().numpy().copy()
        params[f"b{i}"] = m.bias.detach().numpy().copy()
    return MLPModel(spec, dt, params)
