"""Plain-data descriptions of what to fit and on which dataset (no pydantic: pure core).

The HTTP layer validates requests with pydantic and converts them into these dataclasses;
everything below the routes only sees these. What a spec *means* for its kind (whether it uses
the phase, its lifted dimension, its Table I label) is answered by the kind's class, through
:mod:`service.koopman.models` (``uses_phase(spec)``, ``lift_dim(spec)``, ``label(spec)``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal, get_args

from service.errors import InvalidInput

#: the kind names, as the HTTP schema enumerates them; each is a class registered in
#: ``service.koopman.models.registry`` (which refuses to import if the two lists disagree)
ModelKind = Literal["koopman", "linear", "component_linear", "mlp", "integrator", "se2_koopman"]
MODEL_KINDS: tuple[str, ...] = get_args(ModelKind)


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
