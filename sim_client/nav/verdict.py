"""Was the robot safe? One verdict per episode, for the demo and bench-nav reports (issue 13).

:func:`verdict` reads an episode's summary (``sim_client.nav.loop.summarize`` plus the
``incident_log`` that ``navigate`` adds) and names it in words a newcomer can act on:

* ``collision-free``: the goal reached in time, no fall, no robot-wall contact tick;
* ``touched the walls N ticks``: the goal reached, but N 50 Hz ticks had a MuJoCo contact
  between the robot and a wall (the episode counts as a success, not as collision-free);
* ``fell`` / ``stuck`` / ``time limit`` / ``service unavailable``: the goal not reached, for
  that reason (a fall first: it is the worst), with ``, touched the walls N ticks`` appended
  when there was contact too;
* ``rejected: REASON``: the service refused the session (400/422, e.g. ``no_path`` when the
  A* planner finds no path at the clearance), REASON being the error code of the answer.

:func:`cause` is the short failure cause a benchmark table lists (``None`` for a collision-free
success). Pure: no I/O.
"""

from __future__ import annotations

import re
from typing import Any

_OUTCOME_WORDS = {"time_limit": "time limit", "stuck": "stuck", "fell": "fell",
                  "service_unavailable": "service unavailable"}


def rejection_reason(summary: dict[str, Any]) -> str:
    """The error code of the answer that rejected the session (``HTTP 422 no_path: ...`` in
    the incident log -> ``no_path``), or ``unknown``."""
    for inc in reversed(summary.get("incident_log") or []):
        m = re.match(r"HTTP (\d+) (\S+?):", str(inc.get("message", "")))
        if inc.get("kind") == "error" and m and m.group(1) in ("400", "422"):
            return m.group(2)
    return str(summary.get("rejection") or "unknown")


def verdict(summary: dict[str, Any]) -> str:
    """The episode's verdict line (see the module docstring)."""
    contacts = int(summary.get("contacts") or 0)
    touched = f"touched the walls {contacts} tick{'s' if contacts != 1 else ''}"
    outcome = str(summary.get("outcome"))
    if summary.get("fell") or outcome == "fell":
        head = "fell"
    elif outcome == "rejected":
        return f"rejected: {summary.get('rejection') or rejection_reason(summary)}"
    elif summary.get("success"):
        return touched if contacts else "collision-free"
    else:
        head = _OUTCOME_WORDS.get(outcome, outcome.replace("_", " "))
    return f"{head}, {touched}" if contacts else head


def cause(summary: dict[str, Any]) -> str | None:
    """Why an episode is not a collision-free success (its verdict), or None when it is."""
    v = verdict(summary)
    return None if v == "collision-free" else v
