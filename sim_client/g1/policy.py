"""The pretrained unitree_rl_gym G1 policy, batched over many robots (paper section V-A).

The TorchScript file is a stateful module: one LSTM layer (47 -> 64) whose (h, c) live in two
buffers, then an actor MLP Linear(64, 32) -> ELU -> Linear(32, 12). Calling it once per robot
would serialise N robots through one hidden state, so we take its ``state_dict`` and run the same
math in numpy for all N robots at once, each with its own (h, c) row:

    g = W_ih x + b_ih + W_hh h + b_hh,           g = [i, f, gg, o] (PyTorch gate order)
    c' = sigmoid(f) * c + sigmoid(i) * tanh(gg),  h' = sigmoid(o) * tanh(c')
    a = W2 elu(W1 h' + b1) + b2

``tests/sim_client/test_policy.py`` checks it against N single TorchScript calls to 1e-5.
"""

from __future__ import annotations

import functools
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim_client.g1 import constants as C

#: The state_dict keys the numpy policy needs.
WEIGHT_KEYS: tuple[str, ...] = (
    "memory.weight_ih_l0",
    "memory.weight_hh_l0",
    "memory.bias_ih_l0",
    "memory.bias_hh_l0",
    "actor.0.weight",
    "actor.0.bias",
    "actor.2.weight",
    "actor.2.bias",
)


def load_torchscript(path: str | os.PathLike[str]):  # -> torch.jit.ScriptModule
    """Load the TorchScript policy on CPU (torch imported here only)."""
    import torch

    with warnings.catch_warnings():
        # torch 2.13 deprecates torch.jit.load in favour of torch.export, but the upstream
        # policy only exists as TorchScript.
        warnings.simplefilter("ignore", DeprecationWarning)
        return torch.jit.load(str(path), map_location="cpu")


@functools.cache
def _weights_cached(path: str) -> dict[str, np.ndarray]:
    sd = load_torchscript(path).state_dict()
    return {k: sd[k].detach().cpu().numpy().copy() for k in WEIGHT_KEYS}


def load_weights(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """The policy's weights as numpy arrays (``WEIGHT_KEYS``), cached per path per process."""
    return _weights_cached(str(Path(path).resolve()))


def _sigmoid(x: np.ndarray) -> np.ndarray:
    # tanh form: no overflow warning for large |x|, same value as 1 / (1 + exp(-x)).
    return 0.5 * (1.0 + np.tanh(0.5 * x))


@dataclass
class BatchedPolicy:
    """The G1 LSTM policy in float64 numpy, with one (h, c) row per robot.

    Attributes:
        weights: the state_dict tensors as float64 arrays (keys in ``WEIGHT_KEYS``).
        h, c: (N, 64) LSTM state per robot; zeroed by :meth:`reset`.
    """

    weights: dict[str, np.ndarray]
    h: np.ndarray
    c: np.ndarray
    #: sizes of consecutive row blocks whose matrix products are computed block by block, as
    #: if each block were its own batch (None: all rows at once). The products' rounding may
    #: depend on the number of rows (BLAS kernels), the elementwise rest does not: the
    #: collector simulates several of its fixed batches together and keeps each batch's bits.
    row_blocks: tuple[int, ...] | None = None

    @classmethod
    def from_state_dict(cls, state_dict: dict, n: int = 1) -> BatchedPolicy:
        """Build from a ``policy.state_dict()`` (torch tensors or arrays)."""
        w = {}
        for k in WEIGHT_KEYS:
            v = state_dict[k]
            v = v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)
            w[k] = v.astype(np.float64)
        if w["memory.weight_hh_l0"].shape != (4 * C.LSTM_HIDDEN, C.LSTM_HIDDEN):
            raise ValueError("policy LSTM size differs from constants.LSTM_HIDDEN")
        if w["memory.weight_ih_l0"].shape[1] != C.NUM_OBS:
            raise ValueError("policy input size differs from constants.NUM_OBS")
        # Pre-transpose and fuse the two biases once: x @ W.T is the batched form.
        w["w_ih_t"] = np.ascontiguousarray(w["memory.weight_ih_l0"].T)
        w["w_hh_t"] = np.ascontiguousarray(w["memory.weight_hh_l0"].T)
        w["b"] = w["memory.bias_ih_l0"] + w["memory.bias_hh_l0"]
        w["w1_t"] = np.ascontiguousarray(w["actor.0.weight"].T)
        w["w2_t"] = np.ascontiguousarray(w["actor.2.weight"].T)
        z = np.zeros((n, C.LSTM_HIDDEN))
        return cls(weights=w, h=z, c=z.copy())

    @classmethod
    def from_file(cls, path: str | os.PathLike[str], n: int = 1) -> BatchedPolicy:
        """Load the TorchScript file and keep only its weights."""
        return cls.from_state_dict(load_weights(path), n)

    @property
    def n(self) -> int:
        return int(self.h.shape[0])

    def reset(self, n: int | None = None, rows: np.ndarray | slice | None = None) -> None:
        """Zero the LSTM state (all rows, or ``rows``); ``n`` resizes the batch (and drops
        :attr:`row_blocks` unless they still cover ``n`` rows)."""
        if n is not None:
            if self.row_blocks is not None and sum(self.row_blocks) != n:
                self.row_blocks = None
            self.h = np.zeros((n, C.LSTM_HIDDEN))
            self.c = np.zeros((n, C.LSTM_HIDDEN))
        elif rows is None:
            self.h[:] = 0.0
            self.c[:] = 0.0
        else:
            self.h[rows] = 0.0
            self.c[rows] = 0.0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """One policy step for every robot: obs (N, 47) -> actions (N, 12); updates (h, c)."""
        w = self.weights
        x = np.asarray(obs, dtype=np.float64)
        g = self._mm(x, w["w_ih_t"]) + self._mm(self.h, w["w_hh_t"]) + w["b"]
        H = C.LSTM_HIDDEN
        # One sigmoid over all four gates (elementwise: the same values as one per gate, in
        # a third of the numpy calls; the gg block's sigmoid is unused).
        sg = _sigmoid(g)
        i = sg[:, 0:H]
        f = sg[:, H : 2 * H]
        gg = np.tanh(g[:, 2 * H : 3 * H])
        o = sg[:, 3 * H : 4 * H]
        self.c = f * self.c + i * gg
        self.h = o * np.tanh(self.c)
        z = self._mm(self.h, w["w1_t"]) + w["actor.0.bias"]
        z = np.where(z > 0.0, z, np.expm1(np.minimum(z, 0.0)))  # ELU(alpha=1)
        out: np.ndarray = self._mm(z, w["w2_t"]) + w["actor.2.bias"]
        return out

    def _mm(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """a @ b, block by block of rows when :attr:`row_blocks` is set."""
        if self.row_blocks is None or len(self.row_blocks) == 1:
            out: np.ndarray = a @ b
            return out
        out = np.empty((a.shape[0], b.shape[1]))
        start = 0
        for size in self.row_blocks:
            # a C-contiguous row slice: the same operand BLAS sees for a batch of ``size``
            out[start : start + size] = np.ascontiguousarray(a[start : start + size]) @ b
            start += size
        return out
