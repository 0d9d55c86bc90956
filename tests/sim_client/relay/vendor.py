"""The vendor venv (scripts/vendor-venv.sh) as the conformance tests see it.

:func:`vendor_python` is the venv's interpreter (Python 3.10 with ``unitree-sdk2`` 1.0.1 on
``cyclonedds`` 0.10.2, and ``lcm``): ``$KOOPNAV_VENDOR_VENV`` or ``.venv-vendor`` at the
repository root. Where it is missing or broken the calling test is skipped with the reason,
unless ``KOOPNAV_REQUIRE_VENDOR=1`` (set by ``.ci/run``): then it fails, so CI cannot pass by
skipping the tests that check us against the vendors' code.
"""

from __future__ import annotations

import functools
import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
SIDE = Path(__file__).resolve().parent / "vendor_side"
PROBE = ("import sys, cyclonedds, lcm, importlib.metadata as m; "
         "assert sys.version_info[:2] == (3, 10), sys.version; "
         "v = m.version('cyclonedds'); assert v == '0.10.2', v; "
         "v = m.version('unitree-sdk2'); assert v == '1.0.1', v")


@functools.cache
def _probe() -> tuple[str | None, str]:
    """(interpreter, "") when usable, else (None, why)."""
    venv = Path(os.environ.get("KOOPNAV_VENDOR_VENV") or REPO / ".venv-vendor")
    if not venv.is_absolute():
        venv = REPO / venv
    py = venv / "bin" / "python"
    if not py.exists():
        return None, (f"no vendor venv at {venv} (create it with scripts/vendor-venv.sh: "
                      "Python 3.10 with unitree-sdk2 1.0.1, cyclonedds 0.10.2, lcm)")
    r = subprocess.run([str(py), "-c", PROBE], capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        return None, f"the vendor venv {venv} is unusable: {r.stderr.strip()[-400:]}"
    return str(py), ""


def vendor_python() -> str:
    """The vendor venv's interpreter; skips (or, under KOOPNAV_REQUIRE_VENDOR=1, fails) the
    calling test where it is not available."""
    py, why = _probe()
    if py is None:
        if os.environ.get("KOOPNAV_REQUIRE_VENDOR") == "1":
            pytest.fail(f"KOOPNAV_REQUIRE_VENDOR=1 but {why}")
        pytest.skip(why)
    return py


def vendor_bin(name: str) -> str:
    """A console script of the vendor venv (``lcm-gen``)."""
    return str(Path(vendor_python()).parent / name)


def lcm_gen() -> str:
    """``lcm-gen`` of the ``lcm`` package: this venv's (the dev extra ships it), else the
    vendor venv's."""
    import sys

    own = Path(sys.executable).parent / "lcm-gen"
    return str(own) if own.exists() else vendor_bin("lcm-gen")
