"""Named, composable observables for Koopman lifting (paper section V-C).

For a state x in R^n the paper's lifting is

    phi(x) = [x, x^2, ..., x^d, x_i x_j (i < j), sin(x), cos(x), 1]

with all operations element-wise. Each block here is a small object with ``transform`` and
``feature_names`` (after pykoopman's ``observables``); blocks concatenate with ``+`` into a
:class:`Lifting`, whose first n outputs are always the state itself (section IV-A: the state is
recovered from phi by a linear projection).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from service.arrays import FloatArray, IndexArray


class Observable:
    """One block of observables acting on an (N, n) array of states."""

    name: str = "observable"

    def n_features(self, n: int) -> int:
        raise NotImplementedError

    def transform(self, x: FloatArray, out: FloatArray) -> None:
        """Write the (n_features, N) block for states ``x`` given feature-major, (n, N).

        Feature-major (one contiguous row per feature) keeps every element-wise operation on
        contiguous memory; it is what makes lifting cheaper than the regression itself.
        """
        raise NotImplementedError

    def feature_names(self, names: Sequence[str]) -> list[str]:
        raise NotImplementedError

    def __add__(self, other: Observable | Lifting) -> Lifting:
        return Lifting((self,)) + other


class Identity(Observable):
    """phi(x) = x."""

    name = "identity"

    def n_features(self, n: int) -> int:
        return n

    def transform(self, x: FloatArray, out: FloatArray) -> None:
        out[:] = x

    def feature_names(self, names: Sequence[str]) -> list[str]:
        return list(names)


@dataclass(frozen=True)
class Power(Observable):
    """Element-wise powers x^2, ..., x^degree (empty for degree 1)."""

    degree: int
    name = "power"

    def n_features(self, n: int) -> int:
        return n * max(self.degree - 1, 0)

    def transform(self, x: FloatArray, out: FloatArray) -> None:
        n = x.shape[0]
        prev = x
        for k in range(2, self.degree + 1):
            dst = out[(k - 2) * n : (k - 1) * n]
            np.multiply(prev, x, out=dst)
            prev = dst

    def feature_names(self, names: Sequence[str]) -> list[str]:
        return [f"{v}^{k}" for k in range(2, self.degree + 1) for v in names]


class Cross(Observable):
    """Pairwise products x_i x_j for i < j (n (n - 1) / 2 features)."""

    name = "cross"

    def n_features(self, n: int) -> int:
        return n * (n - 1) // 2

    def transform(self, x: FloatArray, out: FloatArray) -> None:
        n = x.shape[0]
        row = 0
        for i in range(n - 1):
            w = n - 1 - i
            np.multiply(x[i : i + 1], x[i + 1 :], out=out[row : row + w])
            row += w

    def feature_names(self, names: Sequence[str]) -> list[str]:
        n = len(names)
        return [f"{names[i]}*{names[j]}" for i in range(n) for j in range(i + 1, n)]


class Trig(Observable):
    """Element-wise sin(x) then cos(x) (2n features)."""

    name = "trig"

    def n_features(self, n: int) -> int:
        return 2 * n

    def transform(self, x: FloatArray, out: FloatArray) -> None:
        n = x.shape[0]
        np.sin(x, out=out[:n])
        np.cos(x, out=out[n:])

    def feature_names(self, names: Sequence[str]) -> list[str]:
        return [f"sin({v})" for v in names] + [f"cos({v})" for v in names]


class Constant(Observable):
    """The constant observable 1."""

    name = "constant"

    def n_features(self, n: int) -> int:
        return 1

    def transform(self, x: FloatArray, out: FloatArray) -> None:
        out[:] = 1.0

    def feature_names(self, names: Sequence[str]) -> list[str]:
        return ["1"]


@dataclass(frozen=True)
class Lifting:
    """A concatenation of observable blocks; the first block must be :class:`Identity`."""

    blocks: tuple[Observable, ...]

    def __add__(self, other: Observable | Lifting) -> Lifting:
        extra = other.blocks if isinstance(other, Lifting) else (other,)
        return Lifting(self.blocks + extra)

    def dim(self, n: int) -> int:
        """Lifted dimension p for an n-dimensional state (commands not counted)."""
        return sum(b.n_features(n) for b in self.blocks)

    def transform(self, x: FloatArray) -> FloatArray:
        """phi(x) for states ``x`` of shape (N, n) -> (N, p) (a transposed feature-major view)."""
        return self.transform_t(np.asarray(x, dtype=np.float64).T).T

    def transform_t(self, xt: FloatArray, out: FloatArray | None = None) -> FloatArray:
        """Feature-major phi: states (n, N) -> features (p, N), optionally into ``out``."""
        xt = np.ascontiguousarray(xt, dtype=np.float64)
        n = xt.shape[0]
        if out is None:
            out = np.empty((self.dim(n), xt.shape[1]))
        row = 0
        for b in self.blocks:
            w = b.n_features(n)
            if w:
                b.transform(xt, out[row : row + w])
            row += w
        return out

    def feature_names(self, names: Sequence[str]) -> list[str]:
        return [f for b in self.blocks for f in b.feature_names(names)]

    def describe(self) -> list[str]:
        return [b.name if not isinstance(b, Power) else f"power{b.degree}" for b in self.blocks]


def paper_lifting(poly_degree: int, cross: bool, trig: bool, constant: bool = True) -> Lifting:
    """The dictionary of section V-C: state, powers up to ``poly_degree``, cross, trig, 1."""
    lift = Lifting((Identity(),))
    if poly_degree > 1:
        lift = lift + Power(poly_degree)
    if cross:
        lift = lift + Cross()
    if trig:
        lift = lift + Trig()
    if constant:
        lift = lift + Constant()
    return lift


def subset_indices(full: Sequence[str], sub: Sequence[str]) -> IndexArray:
    """Positions of the feature names ``sub`` inside ``full`` (for fitting from a shared Gram)."""
    pos = {name: i for i, name in enumerate(full)}
    return np.array([pos[name] for name in sub], dtype=np.intp)
