"""Robot profiles (:mod:`service.robot`): validation naming the field, stored records, and the
built-in g1 against the client's robot constants (written on both sides, checked here)."""

from __future__ import annotations

from typing import Any

import pytest

from service.errors import InvalidInput
from service.robot import (
    DEFAULT,
    DEFAULT_MARGIN,
    G1,
    PATH_CLEARANCE_EXTRA,
    RobotProfile,
    common_profile,
    profile_from_dict,
    stored_profile,
)
from sim_client.g1 import constants as C


def test_g1_is_the_clients_measured_footprint_and_command_bounds() -> None:
    assert [(c.offset[0], c.offset[1], c.radius) for c in G1.footprint] == \
        list(C.G1_MEASURED_FOOTPRINT)
    assert G1.u_min == tuple(lo for lo, _ in C.G1_COMMAND_BOUNDS)
    assert G1.u_max == tuple(hi for _, hi in C.G1_COMMAND_BOUNDS)
    lo, hi = C.TRAIN_COMMAND_RANGE[0]
    assert all(lo <= b <= hi for pair in C.G1_COMMAND_BOUNDS for b in pair)


def test_the_session_path_clearances_are_the_clients() -> None:
    """One definition on each side (the service cannot import sim_client): the A* clearances a
    session tries without a ``clearance`` are the ones the client's loop sends."""
    assert PATH_CLEARANCE_EXTRA == C.PATH_CLEARANCE_EXTRA
    assert all(e > 0 for e in PATH_CLEARANCE_EXTRA)
    assert list(PATH_CLEARANCE_EXTRA) == sorted(PATH_CLEARANCE_EXTRA, reverse=True)


def test_the_service_margin_is_the_clients_and_covers_the_sway() -> None:
    """A client that sends no margin gets the one the client's loop sends (the measured one),
    which is larger than the gait sway the footprint does not contain."""
    assert DEFAULT_MARGIN == C.DEFAULT_MARGIN > C.G1_GAIT_SWAY


def test_a_built_in_name_alone_is_the_built_in_and_fields_override() -> None:
    assert profile_from_dict({"name": "g1"}) == G1
    p = profile_from_dict({"name": "g1", "u_max": [0.5, 0.3, 0.8]})
    assert p.u_max == (0.5, 0.3, 0.8) and p.footprint == G1.footprint
    assert profile_from_dict(p.to_dict()) == p  # the stored JSON reads back the same
    assert p.stored() == p.to_dict() and G1.stored() == {"name": "g1"}
    assert profile_from_dict(G1.stored()) == G1


def test_records_without_a_profile_are_g1() -> None:
    assert stored_profile({"id": "mdl_x", "kind": "koopman"}) == G1 == DEFAULT
    custom = {"name": "bot", "footprint": [{"offset": [0.1, 0], "radius": 0.3}],
              "u_min": [-1, -1, -1], "u_max": [1, 1, 1]}
    assert stored_profile({"robot": custom}).footprint[0].radius == 0.3


@pytest.mark.parametrize(("data", "field"), [
    ("g1", "robot"),
    ({"name": ""}, "robot.name"),
    ({"name": "bot", "u_min": [-1, -1, -1], "u_max": [1, 1, 1]}, "robot.footprint"),
    ({"name": "bot", "footprint": [{"radius": 0.2}], "u_max": [1, 1, 1]}, "robot.u_min"),
    ({"name": "g1", "footprint": []}, "robot.footprint"),
    ({"name": "g1", "footprint": [{"offset": [0, 0], "radius": 0}]}, "robot.footprint[0].radius"),
    ({"name": "g1", "footprint": [{"offset": [0, float("nan")], "radius": 0.2}]},
     "robot.footprint[0].offset[1]"),
    ({"name": "g1", "u_min": [-1, 0.5, -1]}, "robot.u_min[1]"),
    ({"name": "g1", "u_max": [1, 1, -0.1]}, "robot.u_max[2]"),
    ({"name": "g1", "u_min": [0, -1, -1], "u_max": [0, 1, 1]}, "robot.u_max[0]"),
    ({"name": "g1", "u_max": [1, 1, 1e9]}, "robot.u_max[2]"),
    ({"name": "g1", "mass": 35}, "robot.mass"),
])
def test_bad_profiles_name_the_field(data: Any, field: str) -> None:
    with pytest.raises(InvalidInput) as exc:
        profile_from_dict(data)
    assert exc.value.field == field


def test_one_robot_per_fit() -> None:
    other = RobotProfile("bot", G1.footprint, G1.u_min, (0.5, 0.3, 0.8))
    assert common_profile([]) == G1
    assert common_profile([other, other]) == other
    with pytest.raises(InvalidInput) as exc:
        common_profile([G1, G1, other])
    assert exc.value.field == "logs[2]"
