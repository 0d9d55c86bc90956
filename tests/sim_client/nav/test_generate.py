"""The scenario generator (sim_client.nav.generate): seeded, valid, solvable, in range.

Solvability is checked against the real planner (``service.planning.astar.plan_path``, the one
sessions use), not only against the generator's own grid search; the widths are measured on the
obstacles (the narrowest gap between two obstacles that do not touch), not read back from the
generator's design numbers.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from service.geometry import Box, Circle, Obstacle
from service.planning.astar import plan_path
from sim_client.nav import generate as G
from sim_client.nav.scenarios import (
    ScenarioError,
    box_vertices,
    half_width,
    load,
    signed_distance,
    validate,
)

SEEDS = range(6)


def parse_obstacle(ob: dict) -> Obstacle:
    """A generated obstacle (box or circle, the API's JSON) as the planner's dataclass."""
    if ob["type"] == "circle":
        return Circle(tuple(ob["center"]), ob["radius"])
    assert ob["type"] == "box"
    return Box(tuple(ob["center"]), tuple(ob["size"]), ob.get("yaw", 0.0))


def _boundary(ob: dict, step: float | None = None) -> np.ndarray:
    """Points on an obstacle's boundary: box corners (and every ``step`` m along its edges),
    or 64 points round a circle."""
    if ob["type"] == "box":
        v = box_vertices(ob["center"], ob["size"], ob.get("yaw", 0.0))
        if step is None:
            return v
        pts = [np.linspace(a, b, max(2, int(np.linalg.norm(b - a) / step) + 1))
               for a, b in zip(v, np.roll(v, -1, axis=0), strict=True)]
        return np.vstack(pts)
    th = np.linspace(0, 2 * math.pi, 64, endpoint=False)
    return np.asarray(ob["center"]) + ob["radius"] * np.stack([np.cos(th), np.sin(th)], 1)


def _free_between(a: dict, b: dict, obstacles: list[dict]) -> bool:
    """Whether the gap between ``a`` and ``b`` is free space (a passage), not wall: the
    midpoint of some pair of their closest boundary points (1 cm sampling, within 1 mm of the
    closest) is more than 0.1 mm outside every obstacle."""
    pa, pb = _boundary(a, 0.01), _boundary(b, 0.01)
    d = np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)
    i, j = np.nonzero(d <= d.min() + 1e-3)
    mids = (pa[i] + pb[j]) / 2
    sd = np.min([signed_distance(mids, o) for o in obstacles], axis=0)
    return bool((sd > 1e-4).any())


def _gap(a: dict, b: dict) -> float:
    """Distance between two obstacles (<= 0 when they touch). Boxes: the minimum over each
    one's corners of the signed distance to the other (exact for disjoint convex polygons);
    circles: exact through their centres."""
    if a["type"] == "circle" and b["type"] == "circle":
        return float(math.dist(a["center"], b["center"]) - a["radius"] - b["radius"])
    if a["type"] == "circle" or b["type"] == "circle":
        c, o = (a, b) if a["type"] == "circle" else (b, a)
        return float(signed_distance([c["center"]], o)[0] - c["radius"])
    return float(min(signed_distance(_boundary(a), b).min(),
                     signed_distance(_boundary(b), a).min()))


@pytest.mark.parametrize("family", G.FAMILIES)
def test_the_same_seed_gives_the_same_map_and_another_seed_another(family: str) -> None:
    a, b, c = G.generate(family, 3), G.generate(family, 3), G.generate(family, 4)
    assert json.dumps(a) == json.dumps(b)
    assert a["obstacles"] != c["obstacles"]
    assert a["name"] == f"{family}_0003"


@pytest.mark.parametrize("family", G.FAMILIES)
def test_maps_are_valid_and_solvable_by_the_service_planner(family: str) -> None:
    for seed in SEEDS:
        data = G.generate(family, seed)
        sc = validate(data, data["name"])
        assert sc.footprint_name == G.FOOTPRINT
        s, g = sc.start["region"], sc.goal["region"]
        obstacles = [parse_obstacle(o) for o in sc.obstacles]
        # every corner of the start and goal regions to each other, at the session's A*
        # clearance plus the safety margin (the generator's own check)
        for sp, gp in itertools.product([(s[0], s[1]), (s[2], s[3])],
                                        [(g[0], g[1]), (g[2], g[3])]):
            wp, length = plan_path(sc.bounds, obstacles, sp, gp,
                                   half_width(sc.footprint) + G.SOLVE_MARGIN, 0.05)
            assert length > 0 and len(wp) >= 2
        gen = data["generator"]
        # the time limit leaves twice the path at the map's speed
        assert sc.time_limit_s >= 2 * gen["path_length"] / sc.speed


@pytest.mark.parametrize("family", G.FAMILIES)
def test_passages_are_within_the_family_range(family: str) -> None:
    lo, hi = G.RANGES[family]
    narrowest = []
    for seed in SEEDS:
        data = G.generate(family, seed)
        obs = data["obstacles"]
        gaps = [(_gap(a, b), a, b) for a, b in itertools.combinations(obs, 2)]
        # a gap narrower than the minimum between two obstacles is fine when other walls
        # fill it (the boxes tile the walls); a free one would be a sliver
        open_gaps = [d for d, a, b in gaps
                     if d > 1e-5 and (d >= lo or _free_between(a, b, obs))]
        # no sliver: two obstacles either touch or leave at least the family's minimum
        assert min(open_gaps) >= lo - 1e-6, (data["name"], min(open_gaps))
        narrowest.append(min(open_gaps))
        w = data["generator"]["widths"]
        assert lo <= min(w) and max(w) <= hi, (data["name"], w)
    # and the narrow passages really occur (the range is used, not only its top)
    assert min(narrowest) < (lo + hi) / 2


def test_lz_reaches_the_minimum_width_and_has_both_shapes() -> None:
    maps = [G.generate("lz", s) for s in range(30)]
    assert {m["generator"]["shape"] for m in maps} == {"L", "Z"}
    assert min(m["generator"]["width"] for m in maps) < G.MIN_WIDTH + 0.05


def test_the_grid_search_agrees_with_the_planner_on_a_closed_gap() -> None:
    """A wall with a 0.40 m door: closed at the measured footprint's clearance, open at 0.15 m
    (both the generator's check and the service's planner)."""
    free = [(0.0, 0.0, 1.5, 2.0), (1.5, 0.8, 1.6, 1.2), (1.6, 0.0, 3.1, 2.0)]
    bounds = (-0.1, -0.1, 3.2, 2.1)
    walls = G.walls_from_free(free, bounds)
    obstacles = [parse_obstacle(o) for o in walls]
    assert G.grid_path_length(bounds, walls, (0.7, 1.0), (2.4, 1.0), G.SOLVE_CLEARANCE) is None
    length = G.grid_path_length(bounds, walls, (0.7, 1.0), (2.4, 1.0), 0.15)
    assert length is not None and abs(length - 1.7) < 0.1
    plan_path(bounds, obstacles, (0.7, 1.0), (2.4, 1.0), 0.15, 0.05)
    with pytest.raises(Exception, match="no collision-free path"):
        plan_path(bounds, obstacles, (0.7, 1.0), (2.4, 1.0), G.SOLVE_CLEARANCE, 0.05)


def test_walls_tile_the_complement_of_the_free_space() -> None:
    free = [(0.0, 0.0, 2.0, 1.0), (1.0, 1.0, 2.0, 3.0)]
    bounds = (-0.1, -0.1, 2.1, 3.1)
    walls = G.walls_from_free(free, bounds)
    area = sum(w["size"][0] * w["size"][1] for w in walls)
    assert abs(area - (2.2 * 3.2 - 2.0 - 2.0)) < 1e-9
    rng = np.random.default_rng(0)
    pts = rng.uniform(bounds[:2], bounds[2:], size=(2000, 2))
    in_free = np.array([any(r[0] < x < r[2] and r[1] < y < r[3] for r in free) for x, y in pts])
    in_wall = np.array([any(signed_distance([p], w)[0] < 0 for w in walls) for p in pts])
    assert not (in_free & in_wall).any() and (in_free | in_wall).all()


def test_unknown_family_and_bad_seed_are_refused() -> None:
    with pytest.raises(ScenarioError, match="unknown family 'spiral'"):
        G.generate("spiral", 0)
    with pytest.raises(ScenarioError, match="seed"):
        G.generate("maze", -1)


def test_write_family_writes_loadable_files(tmp_path: Path) -> None:
    paths = G.write_family("doors", 2, tmp_path, seed0=5)
    assert [p.name for p in paths] == ["doors_0005.json", "doors_0006.json"]
    sc = load(paths[1])
    assert sc.name == "doors_0006"
    assert json.loads(paths[0].read_text()) == G.generate("doors", 5)
    # the same map again leaves its file alone (bench-nav's resume compares time stamps)
    stamp = paths[0].stat().st_mtime_ns
    G.write_family("doors", 1, tmp_path, seed0=5)
    assert paths[0].stat().st_mtime_ns == stamp
