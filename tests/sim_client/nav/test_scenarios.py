"""Scenarios (paper section VI-D): the built-ins, validation, sampling, signed distances.

Nothing here needs the simulator or a service.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_client.nav import scenarios as S


def test_every_builtin_loads_and_samples_inside_its_sets() -> None:
    assert {"corridor_70", "corridor_55", "corridor_46", "corridor_offset", "corridor_L",
            "maze_90", "maze_80"} <= set(S.names())
    for name in S.names():
        sc = S.load(name)
        (sx, sy, _), (gx, gy) = sc.sample(3)
        assert S.min_signed_distance([[sx, sy], [gx, gy]], sc.obstacles).min() >= \
            S.circumscribed_radius(sc.footprint)
    assert S.load("corridor_55").footprint == [{"offset": [0.0, 0.0], "radius": 0.2}]
    assert len(S.load("maze_90").footprint) == 2
    assert S.load("corridor_70").sample(5) == S.load("corridor_70").sample(5)


def test_sample_keeps_the_clearance_asked_for() -> None:
    """A benchmark draws pairs clear of its widest footprint, so the planner never rejects one
    (corridor_L seed 0 used to draw a goal 0.205 m from a wall, under g1_measured_k3's 0.213 m)."""
    sc = S.load("corridor_L")
    need = S.half_width(sc.with_footprint("g1_measured_k3").footprint)
    assert need == pytest.approx(0.213, abs=1e-3)
    for seed in range(40):
        (sx, sy, _), (gx, gy) = sc.sample(seed, need)
        assert S.min_signed_distance([[sx, sy], [gx, gy]], sc.obstacles).min() >= need
    with pytest.raises(S.ScenarioError, match=r"no start 5\.000 m from every wall"):
        sc.sample(0, 5.0)


def _base() -> dict[str, Any]:
    return copy.deepcopy(S.load("corridor_70").raw)


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda d: d["obstacles"].append({"type": "blob", "center": [1, 1]}),
         "unknown shape 'blob'"),
        (lambda d: d.update(start={"region": [1.7, 1.0, 2.0, 1.2]}), "start overlaps obstacles[0]"),
        (lambda d: d.update(goal={"region": [5.0, 1.0, 5.5, 2.0]}),
         "goal: (5.00, 1.00) is outside"),
        (lambda d: d.update(footprint="huge"), "unknown footprint 'huge'"),
        (lambda d: d.update(time_limit_s=-1), "time_limit_s"),
        (lambda d: d["obstacles"].append({"type": "polygon", "vertices": [[0, 0], [1, 1], [1, 0],
                                                                          [0, 1]]}), "convex"),
    ],
)
def test_invalid_scenario_gets_one_clear_error(edit: Callable[[dict[str, Any]], Any],
                                              needle: str) -> None:
    data = _base()
    edit(data)
    with pytest.raises(S.ScenarioError) as ei:
        S.validate(data, "bad.json")
    assert needle in str(ei.value) and str(ei.value).startswith("scenario bad.json is invalid")


def test_several_problems_are_reported_together_and_unknown_names_list_builtins(
        tmp_path: Path) -> None:
    data = _base()
    data["obstacles"].append({"type": "blob"})
    data["goal"] = {"region": [9, 9, 9.5, 9.5]}
    with pytest.raises(S.ScenarioError, match=r"blob.*; goal: .* outside"):
        S.validate(data)
    with pytest.raises(S.ScenarioError, match="corridor_55, corridor_70"):
        S.load("corridor_99")
    bad = tmp_path / "x.json"
    bad.write_text("{not json")
    with pytest.raises(S.ScenarioError, match="cannot read JSON"):
        S.load(bad)


def test_violation_depth_and_signed_distances() -> None:
    box = {"type": "box", "center": [0.0, 0.0], "size": [2.0, 2.0], "yaw": 0.0}
    fp = [{"offset": [0.0, 0.0], "radius": 0.2}]
    assert S.violation_depth(fp, [box], 1.5, 0.0, 0.0) == 0.0
    assert S.violation_depth(fp, [box], 1.1, 0.0, 0.0) == pytest.approx(0.1)
    assert S.signed_distance([[0.0, 0.0]], box)[0] == pytest.approx(-1.0)
    seg = {"type": "segment", "a": [0.0, 0.0], "b": [1.0, 0.0]}
    assert S.signed_distance([[0.5, 0.3]], seg)[0] == pytest.approx(0.3)
    # The measured footprint's front circle reaches the hands 0.37 m ahead of the pelvis.
    g1, _ = S.resolve_footprint("g1_measured")
    wall = {"type": "box", "center": [1.6, 0.0], "size": [0.2, 2.0]}
    assert S.violation_depth(fp, [wall], 1.1, 0.0, 0.0) == 0.0
    assert S.violation_depth(g1, [wall], 1.1, 0.0, 0.0) > 0.0


def test_g1_footprint_clearance_against_known_walls() -> None:
    """The measured footprint's signed distance to walls at known places: a wall along the
    heading sees the half width (0.194 m), a wall ahead the front circle's reach
    (0.243 + 0.191 m), a turned robot its rotated circles; and the body's extreme points
    (the measured extent x -0.192..0.369, y -0.193..0.191, on the axes) lie inside it."""
    fp, _ = S.resolve_footprint("g1_measured")
    assert S.half_width(fp) == pytest.approx(0.194)
    side = [{"type": "box", "center": [0.0, 0.8], "size": [4.0, 1.0]}]  # face at y = 0.3
    assert S.clearance(fp, side, 0.0, 0.0, 0.0) == pytest.approx(0.3 - 0.194)
    ahead = [{"type": "box", "center": [1.1, 0.0], "size": [1.0, 4.0]}]  # face at x = 0.6
    assert S.clearance(fp, ahead, 0.0, 0.0, 0.0) == pytest.approx(0.6 - 0.434)
    # turned 90 degrees left, the front circle faces the side wall
    assert S.clearance(fp, side, 0.0, 0.0, math.pi / 2) == pytest.approx(0.3 - 0.434)
    assert S.violation_depth(fp, side, 0.0, 0.0, math.pi / 2) == pytest.approx(0.434 - 0.3)
    assert S.clearance(fp, [], 0.0, 0.0, 0.0) == math.inf
    body = np.array([[0.369, 0.0], [-0.192, 0.0], [0.0, 0.193], [0.0, -0.193]])
    c = S.footprint_centres(fp, 0.0, 0.0, 0.0)
    r = np.array([f["radius"] for f in fp])
    inside = np.linalg.norm(body[:, None] - c[None], axis=2) <= r[None] + 1e-9
    assert inside.any(axis=1).all()
