"""``koopnav-service --help``: every option says what it does and shows its default, the
settings' own (never restated)."""

from __future__ import annotations

from service.cli import build_parser
from service.core.config import Settings


def test_every_option_has_help_with_its_default() -> None:
    parser = build_parser()
    formatter = parser._get_formatter()
    for a in parser._actions:
        if a.option_strings == ["-h", "--help"]:
            continue
        shown = formatter._get_help_string(a) or ""
        assert "(default: " in shown, a.option_strings
    text = parser.format_help()
    defaults = Settings.model_fields
    for name in ("host", "port", "store"):
        assert f"$KOOPNAV_{name.upper()}, else {defaults[name].default}" in " ".join(
            text.split()), name
    assert "issue" not in text
