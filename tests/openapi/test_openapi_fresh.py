"""openapi/openapi.json must match what the app generates (regenerate with the script)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[2]


def _gen_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("gen_openapi", ROOT / "scripts/gen_openapi.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_openapi_json_is_fresh() -> None:
    path = ROOT / "openapi" / "openapi.json"
    assert path.exists(), "run: python scripts/gen_openapi.py"
    assert path.read_text(encoding="utf-8") == _gen_module().render(), (
        "openapi/openapi.json is stale; run: python scripts/gen_openapi.py"
    )


def test_every_operation_takes_one_content_type() -> None:
    """Client generators (openapi-python-client) break on an operation with two request
    content types; fits and sweeps have a JSON operation and a multipart ``/upload`` one."""
    doc = json.loads((ROOT / "openapi" / "openapi.json").read_text(encoding="utf-8"))
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            content = op.get("requestBody", {}).get("content", {})
            assert len(content) <= 1, f"{method.upper()} {path} takes {sorted(content)}"
    for path in ("/v1/fits", "/v1/sweeps"):
        assert set(doc["paths"][path]["post"]["requestBody"]["content"]) == {"application/json"}
        upload = doc["paths"][f"{path}/upload"]["post"]["requestBody"]["content"]
        assert set(upload) == {"multipart/form-data"}
    assert "FitBody" in doc["components"]["schemas"]


def test_operation_ids_are_the_route_names() -> None:
    doc = json.loads((ROOT / "openapi" / "openapi.json").read_text(encoding="utf-8"))
    ids = [op["operationId"] for ops in doc["paths"].values() for op in ops.values()]
    assert len(ids) == len(set(ids))
    assert {"upload_log", "start_fit", "start_fit_upload", "mpc", "create_session",
            "step_session"} <= set(ids)
