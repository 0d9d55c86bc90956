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


def test_fits_document_both_content_types() -> None:
    doc = json.loads((ROOT / "openapi" / "openapi.json").read_text(encoding="utf-8"))
    for path in ("/v1/fits", "/v1/sweeps"):
        content = doc["paths"][path]["post"]["requestBody"]["content"]
        assert set(content) == {"application/json", "multipart/form-data"}
    assert "FitBody" in doc["components"]["schemas"]
