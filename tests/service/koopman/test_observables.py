import numpy as np
import pytest

from service.koopman.models.lifted import STATE_NAMES
from service.koopman.observables import Cross, Identity, Power, Trig, paper_lifting

# Table I's lifted dimensions, counting the 3 command entries.
TABLE_I = [
    (8, 3, True, True, 72),
    (8, 2, True, True, 64),
    (8, 3, True, False, 56),
    (6, 3, True, True, 49),
    (6, 2, True, True, 43),
    (6, 3, True, False, 37),
]


@pytest.mark.parametrize(("n", "d", "cross", "trig", "expected"), TABLE_I)
def test_lift_dims_match_table_i(n: int, d: int, cross: bool, trig: bool, expected: int) -> None:
    lift = paper_lifting(d, cross, trig)
    assert lift.dim(n) + 3 == expected
    x = np.random.default_rng(0).normal(size=(5, n))
    assert lift.transform(x).shape == (5, expected - 3)
    assert len(lift.feature_names(STATE_NAMES[:n])) == expected - 3


def test_first_entries_are_the_state_and_values_are_right() -> None:
    x = np.array([[0.5, -2.0, 3.0]])
    lift = paper_lifting(3, True, True)
    phi = lift.transform(x)[0]
    names = lift.feature_names(["a", "b", "c"])
    val = dict(zip(names, phi, strict=True))
    np.testing.assert_array_equal(phi[:3], x[0])
    assert val["a^2"] == 0.25 and val["b^3"] == -8.0
    assert val["a*b"] == -1.0 and val["b*c"] == -6.0 and val["a*c"] == 1.5
    assert val["sin(c)"] == np.sin(3.0) and val["cos(a)"] == np.cos(0.5)
    assert val["1"] == 1.0


def test_blocks_compose_with_plus() -> None:
    lift = Identity() + Power(2) + Cross() + Trig()
    assert lift.describe() == ["identity", "power2", "cross", "trig"]
    assert lift.dim(4) == 4 + 4 + 6 + 8
