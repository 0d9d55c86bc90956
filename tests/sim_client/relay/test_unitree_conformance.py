"""Our Unitree IDL declarations against the vendor's: equal XTypes type identifiers.

DDS endpoints match only when their types are assignable, which for these ``final`` structs
means equal type identifiers; a mismatch is not an error anywhere, the relay just never hears
the robot (and on Cyclone 0.10.2 a peer resolving our foreign type objects crashed, issue 12).
The identifiers of our classes (cyclonedds 11, this interpreter) are computed the same way as
those of Unitree's own generated classes (``unitree-sdk2`` 1.0.1 on cyclonedds 0.10.2, the
vendor venv's Python 3.10, ``vendor_side/type_ids.py``): the minimal and the complete hash of
the TypeInformation each announces in discovery. No DDS entity is created on either side.
"""

from __future__ import annotations

import json
import subprocess
from typing import Any

import pytest

pytest.importorskip("cyclonedds")

from sim_client.relay import unitree as U
from tests.sim_client.relay.vendor import SIDE, vendor_python

#: every type the relay sends (Request_) or reads (Response_, SportModeState_), with the
#: structs nested in them: a nested mismatch shows up here by name, not only as a parent hash
OURS = [U.RequestIdentity_, U.RequestLease_, U.RequestPolicy_, U.RequestHeader_, U.Request_,
        U.ResponseStatus_, U.ResponseHeader_, U.Response_, U.TimeSpec_, U.IMUState_,
        U.PathPoint_, U.SportModeState_]


def _ids(cls: Any) -> dict[str, str]:
    ti = cls.__idl__.get_type_info()
    return {"minimal": ti.minimal.typeid_with_size.type_id.equivalence_hash.hex(),
            "complete": ti.complete.typeid_with_size.type_id.equivalence_hash.hex()}


@pytest.fixture(scope="module")
def vendor_ids() -> dict[str, dict[str, str]]:
    r = subprocess.run([vendor_python(), str(SIDE / "type_ids.py")], capture_output=True,
                       text=True, timeout=120, check=True)
    return dict(json.loads(r.stdout))


@pytest.mark.parametrize("cls", OURS, ids=lambda c: c.__name__)
def test_type_ids_equal_the_vendors(cls: Any, vendor_ids: dict[str, dict[str, str]]) -> None:
    name = cls.__idl_typename__
    assert name in vendor_ids, f"the vendor SDK has no {name}"
    assert _ids(cls) == vendor_ids[name], name


def test_the_robot_side_hashes_are_the_ones_in_issue_12(
        vendor_ids: dict[str, dict[str, str]]) -> None:
    """The vendor side is the one the issue measured on the robot's stack (a guard against a
    vendor venv silently built from other versions)."""
    assert vendor_ids["unitree_api.msg.dds_.Request_"]["minimal"].startswith("cba4dc96")
    assert vendor_ids["unitree_go.msg.dds_.SportModeState_"]["minimal"].startswith("9fa6ccdc")
