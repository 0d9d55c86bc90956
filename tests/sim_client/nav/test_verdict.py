"""Episode verdicts (sim_client.nav.verdict): what the demo and bench-nav say per episode."""

from __future__ import annotations

from typing import Any

import pytest

from sim_client.nav.verdict import cause, rejection_reason, verdict


def _s(outcome: str, contacts: int = 0, fell: bool = False, **kw: Any) -> dict[str, Any]:
    success = outcome == "goal_reached" and not fell
    return {"outcome": outcome, "contacts": contacts, "fell": fell, "success": success,
            "collision_free_success": success and contacts == 0, **kw}


@pytest.mark.parametrize(("summary", "expected"), [
    (_s("goal_reached"), "collision-free"),
    (_s("goal_reached", contacts=6), "touched the walls 6 ticks"),
    (_s("goal_reached", contacts=1), "touched the walls 1 tick"),
    (_s("stuck"), "stuck"),
    (_s("stuck", contacts=87), "stuck, touched the walls 87 ticks"),
    (_s("time_limit"), "time limit"),
    (_s("fell", contacts=3, fell=True), "fell, touched the walls 3 ticks"),
    # a fall seen in the tick rows outranks the loop's outcome
    (_s("time_limit", fell=True), "fell"),
    (_s("service_unavailable"), "service unavailable"),
])
def test_verdicts(summary: dict[str, Any], expected: str) -> None:
    assert verdict(summary) == expected
    assert cause(summary) == (None if expected == "collision-free" else expected)


def test_a_rejected_session_names_the_service_error_code() -> None:
    s = _s("rejected", incident_log=[
        {"t": 0.0, "kind": "error", "message": "HTTP 422 no_path: no collision-free path from "
         "start to goal with clearance 0.213 m", "action": "zero velocity (stand)"}])
    assert rejection_reason(s) == "no_path"
    assert verdict(s) == cause(s) == "rejected: no_path"
    assert verdict(_s("rejected")) == "rejected: unknown"
