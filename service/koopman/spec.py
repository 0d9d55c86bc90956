"""Plain-data descriptions of what to fit and on which dataset (no pydantic: pure core).

The HTTP layer validates requests with pydantic and converts them into these dataclasses;
everything below the routes only sees these.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

from service.errors import InvalidInput

ModelKind = Literal["koopman", "linear", "component_linear", "mlp", "integrator", "se2_koopman"]
MODEL_KINDS: tuple[str, ...] = (
    "koopman",
    "linear",
    "component_linear",
    "mlp",
    "integrator",
    "se2_koopman",
)
#: kinds whose model can use the gait-phase clock as part of its state
PHASE_KINDS: frozenset[str] = frozenset({"koopman", "linear", "mlp", "se2_koopman"})


@dataclass(frozen=True)
class ModelSpec:
    """What model to fit.

    ``poly_degree``, ``cross`` and ``trig`` select the observables of section V-C; they apply to
    ``koopman`` (lifting the whole state) and ``se2_koopman`` (lifting only the
    heading-independent part [vx, vy, wz(, sin 2 pi c, cos 2 pi c)]).
    ``phase`` appends the gait clock [sin 2 pi c, cos 2 pi c] to the state (the paper's "PA").
    """

    #: The default is what the benchmarks chose: on the G1 the SE(2)-structured model predicts
    #: 12 steps 9x better than the paper's (docs/prediction_benchmark.md); ask for
    #: ``kind="koopman"`` for the paper's model.
    kind: str = "se2_koopman"
    poly_degree: int = 3
    cross: bool = True
    trig: bool = True
    phase: bool = True
    spectral_clipping: bool = True
    ridge: float = 0.0
    # MLP baseline (paper section V-D): two hidden layers [32, 32], ReLU, 400 epochs.
    hidden: tuple[int, ...] = (32, 32)
    epochs: int = 400
    learning_rate: float = 1e-3
    batch_size: int = 1024
    max_train_samples: int = 200_000

    def __post_init__(self) -> None:
        if self.kind not in MODEL_KINDS:
            raise InvalidInput(
                f"unknown model kind {self.kind!r}; valid kinds: {', '.join(MODEL_KINDS)}",
                field="model.kind",
            )
        if not 1 <= self.poly_degree <= 3:
            raise InvalidInput("poly_degree must be 1, 2 or 3", field="model.poly_degree")
        if self.ridge < 0:
            raise InvalidInput("ridge must be >= 0", field="model.ridge")
        if self.epochs < 1:
            raise InvalidInput("epochs must be >= 1", field="model.epochs")
        if any(h < 1 for h in self.hidden):
            raise InvalidInput("hidden layer sizes must be >= 1", field="model.hidden")

    @property
    def uses_phase(self) -> bool:
        return self.phase and self.kind in PHASE_KINDS

    def label(self) -> str:
        """Table I style name, e.g. ``Koopman-PA (Poly3+Cross+Trig)``."""
        pa = "PA" if self.uses_phase else "NP"
        if self.kind in ("koopman", "se2_koopman"):
            parts = [f"Poly{self.poly_degree}"]
            if self.cross:
                parts.append("Cross")
            if self.trig:
                parts.append("Trig")
            head = "Koopman" if self.kind == "koopman" else "SE2-Koopman"
            return f"{head}-{pa} ({'+'.join(parts)})"
        if self.kind == "linear":
            return f"Linear-{pa}"
        if self.kind == "mlp":
            return f"MLP-{pa}"
        if self.kind == "component_linear":
            return "Component-Wise Linear"
        return "Integrator"

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelSpec:
        d = dict(d)
        if "hidden" in d:
            d["hidden"] = tuple(d["hidden"])
        return cls(**d)


@dataclass(frozen=True)
class DatasetSpec:
    """How logs become transitions (paper section V-B); see ``service.koopman.dataset``."""

    dt: float = 0.5
    window: int = 16
    #: windows start every ``window_stride`` raw samples (1 = every sample)
    window_stride: int = 1
    validation_fraction: float = 0.2
    seed: int = 0
    rollout_horizon: int = 12

    def __post_init__(self) -> None:
        if not self.dt > 0:
            raise InvalidInput("dt must be > 0", field="dt")
        if self.window < 2:
            raise InvalidInput("window must be >= 2 steps", field="window")
        if self.window_stride < 1:
            raise InvalidInput("window_stride must be >= 1", field="window_stride")
        if not 0.0 <= self.validation_fraction < 1.0:
            raise InvalidInput("validation_fraction must be in [0, 1)", field="validation_fraction")
        if self.rollout_horizon < 1:
            raise InvalidInput("rollout_horizon must be >= 1", field="rollout_horizon")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


#: command entries counted into the lifted dimension, as Table I does
N_COMMANDS = 3


def lift_dim(spec: ModelSpec) -> int | None:
    """Lifted dimension of ``spec`` counted as Table I does (observables + 3 commands), or None
    for kinds that lift nothing (integrator, component-wise linear, MLP).

    Computed from the spec alone, before any data is read, so an oversized fit can be refused
    at the door: ``koopman`` lifts the whole state (6, or 8 with phase), ``se2_koopman`` only
    [vx, vy, wz] (plus the 2 phase entries), ``linear`` uses phi = x.
    """
    from service.koopman.observables import paper_lifting  # pure numpy; avoids an import cycle

    if spec.kind == "koopman":
        n = 8 if spec.uses_phase else 6
        return paper_lifting(spec.poly_degree, spec.cross, spec.trig).dim(n) + N_COMMANDS
    if spec.kind == "se2_koopman":
        n = 5 if spec.uses_phase else 3
        return paper_lifting(spec.poly_degree, spec.cross, spec.trig).dim(n) + N_COMMANDS
    if spec.kind == "linear":
        return (8 if spec.uses_phase else 6) + N_COMMANDS
    return None
