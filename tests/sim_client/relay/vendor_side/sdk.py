"""Import Unitree's ``unitree_sdk2py`` (PyPI ``unitree-sdk2`` 1.0.1) without its top-level
``__init__``, which imports a ``b2`` package the wheel does not ship.

The package object is registered with its real directory as ``__path__``, so every submodule
(``idl``, ``rpc``, ``core``, ``utils``) is the vendor's file, imported by the normal machinery
and resolving its own relative imports; nothing is copied or patched. Runs under the vendor
venv's Python 3.10 only.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types
from pathlib import Path
from typing import Any


def load(module: str) -> Any:
    """``unitree_sdk2py.<module>``, e.g. ``load("idl.unitree_api.msg.dds_")``."""
    if "unitree_sdk2py" not in sys.modules:
        spec = importlib.util.find_spec("cyclonedds")
        assert spec is not None and spec.origin is not None, "cyclonedds is not installed"
        site = Path(spec.origin).resolve().parents[1]
        pkg = types.ModuleType("unitree_sdk2py")
        pkg.__path__ = [str(site / "unitree_sdk2py")]
        sys.modules["unitree_sdk2py"] = pkg
    return importlib.import_module(f"unitree_sdk2py.{module}")
