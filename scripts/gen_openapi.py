"""Write ``openapi/openapi.json`` from the app (``--check``: exit 1 if the file is stale)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUTPUT = ROOT / "openapi" / "openapi.json"


def render() -> str:
    """The OpenAPI document as written to disk: sorted keys, indent 2, trailing newline."""
    sys.path.insert(0, str(ROOT))
    from service.core.config import Settings
    from service.main import create_app

    # Explicit default settings: the document must not depend on the caller's KOOPNAV_* env.
    app = create_app(Settings(_env_file=None, store=Path("./koopnav-store")))
    return json.dumps(app.openapi(), indent=2, sort_keys=True) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--check", action="store_true", help="fail if the file is out of date")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        current = OUTPUT.read_text(encoding="utf-8") if OUTPUT.exists() else ""
        if current != text:
            print(f"{OUTPUT.relative_to(ROOT)} is stale; run python scripts/gen_openapi.py")
            return 1
        return 0
    OUTPUT.parent.mkdir(parents=True, exist_ok=True)
    OUTPUT.write_text(text, encoding="utf-8")
    print(f"wrote {OUTPUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
