"""Print the XTypes type identifiers of the vendor's classes as JSON (vendor venv only).

``python type_ids.py`` -> ``{"unitree_api.msg.dds_.Request_": {"minimal": hex, "complete":
hex}, ...}`` for every type the relay sends or reads (and the structs nested in them). The
identifiers are Cyclone's own (``IdlStruct.__idl__.get_type_info()``, the TypeInformation a
participant announces in discovery, on which endpoint matching decides); no DDS entity is
created, so nothing joins a domain.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[4]))  # the repository root

from tests.sim_client.relay.vendor_side.sdk import load

NAMES = {
    "idl.unitree_api.msg.dds_": ["RequestIdentity_", "RequestLease_", "RequestPolicy_",
                                 "RequestHeader_", "Request_", "ResponseStatus_",
                                 "ResponseHeader_", "Response_"],
    "idl.unitree_go.msg.dds_": ["TimeSpec_", "IMUState_", "PathPoint_", "SportModeState_"],
}


def type_ids(cls: Any) -> dict[str, str]:
    """Minimal and complete equivalence hashes (hex) of an IDL struct class."""
    ti = cls.__idl__.get_type_info()
    return {"minimal": ti.minimal.typeid_with_size.type_id.equivalence_hash.hex(),
            "complete": ti.complete.typeid_with_size.type_id.equivalence_hash.hex()}


def main() -> int:
    out: dict[str, dict[str, str]] = {}
    for module, names in NAMES.items():
        m = load(module)
        for name in names:
            cls = getattr(m, name)
            out[cls.__idl_typename__] = type_ids(cls)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
