"""What every ``koopnav-sim`` subcommand parses alike: value parsers, shared options, the help
formatter. A leaf: it imports nothing of ``sim_client`` but the errors.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sim_client.errors import ConfigError
from sim_client.nav.loop import DEFAULT_MAX_ESCAPES, ON_RELAXED, NavConfig

ASSETS_HELP = "G1 assets dir (default: $KOOPNAV_G1_ASSETS, then the user cache)"
LATENCY_HELP = ("latency-faithful: the robot walks on the old command while the service "
                "computes (default: the physics waits)")


def _show(value: Any) -> str:
    """A default as one would type it on the command line (lists and ranges comma-joined;
    an empty one is "none")."""
    if isinstance(value, (list, tuple)):
        return ",".join(_show(v) for v in value) or "none"
    return str(value) if value != "" else "none"


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with each option's default appended, as it would be typed; options without
    a value (flags) and options whose default is ``None`` (their help says what happens)
    get none."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if ("%(default)" in text or "default" in text or action.nargs == 0
                or action.default in (None, argparse.SUPPRESS) or action.required):
            return text
        return f"{text} (default: {_show(action.default).replace('%', '%%')})"


def add_command(sub: argparse._SubParsersAction[argparse.ArgumentParser], name: str,
                help: str, description: str | None = None) -> argparse.ArgumentParser:
    """A subcommand parser with :class:`HelpFormatter`."""
    return sub.add_parser(name, help=help, description=description or help,
                          formatter_class=HelpFormatter)


def parse_range(text: str) -> tuple[float, float]:
    """``LO,HI`` or a single ``A`` meaning ``-A,A``."""
    parts = [float(p) for p in text.split(",")]
    if len(parts) == 1:
        return (-abs(parts[0]), abs(parts[0]))
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected LO,HI or A, got {text!r}")
    return (parts[0], parts[1])


def csv_list(text: str) -> list[str]:
    """``a,b,c`` -> ``["a", "b", "c"]`` (blanks dropped)."""
    return [t.strip() for t in text.split(",") if t.strip()]


def model_ids(items: list[str]) -> dict[str, str]:
    """``KEY=ID`` flags -> dict; :class:`ConfigError` on a malformed one."""
    given = {}
    for kv in items:
        key, sep, mid = kv.partition("=")
        if not sep or not mid:
            raise ConfigError(f"--model-id: expected KEY=ID, got {kv!r}")
        given[key] = mid
    return given


def json_object(text: str) -> dict[str, Any]:
    """Inline JSON or ``@FILE``; must be a JSON object (``--spec``)."""
    if text.startswith("@"):
        try:
            text = Path(text[1:]).read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"--spec: cannot read {text[1:]}: {exc}") from exc
    try:
        spec = json.loads(text)
    except ValueError as exc:
        raise ConfigError(f"--spec is not valid JSON: {exc}") from exc
    if not isinstance(spec, dict):
        raise ConfigError("--spec must be a JSON object")
    return spec


def command_line(argv: Sequence[str]) -> str:
    """The command as typed, recorded in benchmark reports."""
    return " ".join(["koopnav-sim", *map(shlex.quote, argv)])


def optional_path(value: str | None) -> Path | None:
    return Path(value) if value else None


# --- options several subcommands share -----------------------------------------------------------


def add_server(p: argparse.ArgumentParser) -> None:
    p.add_argument("--server", required=True,
                   help="service base URL, e.g. http://127.0.0.1:8000")


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def nonnegative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def add_controller(p: argparse.ArgumentParser) -> None:
    """--weight-yaw, --slow-distance, --on-relaxed and --max-escapes (NavConfig's)."""
    p.add_argument("--weight-yaw", type=float, default=None,
                   help="MPC heading weight (the sessions API's weight_yaw); default: the "
                   "service's")
    p.add_argument("--slow-distance", type=nonnegative_float, default=None,
                   help="speed limit near the walls (the sessions API's slow_distance, m): "
                   "within this clearance beyond the margin the MPC's command box shrinks in "
                   "proportion; 0: off; default: the service's (docs/navigation.md)")
    p.add_argument("--on-relaxed", choices=ON_RELAXED, default=ON_RELAXED[0],
                   help="what a relaxed MPC answer does: within_margin follows it when its "
                   "violation is at most the margin and stands otherwise, stand always stands, "
                   "follow always follows (default within_margin, docs/navigation.md)")
    p.add_argument("--max-escapes", type=nonnegative_int, default=DEFAULT_MAX_ESCAPES,
                   help="steps out of the margin an episode: on a relaxed answer it does not "
                   f"follow while the footprint is inside its margin, the robot steps "
                   f"{NavConfig.escape_m:g} m at {NavConfig.escape_speed:g} m/s the way the "
                   "map's clearance grows most instead of standing there; 0: stand (default "
                   f"{DEFAULT_MAX_ESCAPES}, docs/navigation.md)")


def add_assets(p: argparse.ArgumentParser) -> None:
    p.add_argument("--assets", help=ASSETS_HELP)


def add_no_progress(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def add_model_id(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model-id", action="append", metavar="KEY=ID", default=[],
                   help="use this model id for KEY instead of fitting it; repeatable")


def add_dataset(p: argparse.ArgumentParser, trajectories: int, duration: float) -> None:
    """``--logs`` or the collection settings of a benchmark's dataset."""
    p.add_argument("--logs", help="fit from these logs instead of collecting (default: collect)")
    p.add_argument("--trajectories", type=int, default=trajectories, help="when collecting")
    p.add_argument("--duration", type=float, default=duration, help="when collecting, s")
    p.add_argument("--workers", type=int, default=2, help="collection processes")
