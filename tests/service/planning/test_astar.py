"""A* on the inflated occupancy grid: maze paths, exact clearance, closed mazes, bad end points."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from service.errors import InvalidInput, PlanningError
from service.geometry import Box, Circle, Obstacle, Polygon, Segment
from service.planning import plan_path
from tests.helpers import MAZE_BOUNDS, MAZE_GOAL, MAZE_START, maze, polyline_min_distance

CLEARANCE = 0.25
RES = 0.05


def test_maze_path_is_clear_and_sparse() -> None:
    obstacles = maze()
    wps, length = plan_path(MAZE_BOUNDS, obstacles, MAZE_START, MAZE_GOAL, CLEARANCE, RES)
    assert wps.shape[1] == 2 and 3 <= len(wps) <= 12  # sparse, but it must turn around walls
    np.testing.assert_allclose(wps[0], MAZE_START)
    np.testing.assert_allclose(wps[-1], MAZE_GOAL)
    assert length == pytest.approx(np.sum(np.linalg.norm(np.diff(wps, axis=0), axis=1)))
    # the walls force a detour: well above the straight-line distance
    assert length > np.hypot(4.0, 2.0) + 1.0
    # clearance along every segment (sampled every 5 mm; line of sight is exact, grid steps
    # may dip by a fraction of a cell)
    assert polyline_min_distance(obstacles, wps) >= CLEARANCE - RES / 2
    # and inside the bounds by the clearance too
    assert np.all(wps >= np.array(MAZE_BOUNDS[:2]) + CLEARANCE - 1e-9)
    assert np.all(wps <= np.array(MAZE_BOUNDS[2:]) - CLEARANCE + 1e-9)


def test_open_map_is_one_straight_segment() -> None:
    wps, length = plan_path((0, 0, 5, 5), [], (1, 1), (4, 3), 0.2, 0.1)
    assert len(wps) == 2 and length == pytest.approx(np.hypot(3, 2))


def test_every_obstacle_kind_is_avoided() -> None:
    obstacles: list[Obstacle] = [
        Circle((2.0, 2.0), 0.6),
        Box((4.0, 1.0), (0.8, 0.4), yaw=0.5),
        Polygon(((5.5, 3.0), (6.5, 3.2), (6.0, 4.2))),
        Segment((3.0, 3.0), (3.0, 5.0)),
    ]
    wps, _ = plan_path((0, 0, 8, 6), obstacles, (0.5, 0.5), (7.5, 5.5), 0.3, 0.05)
    assert polyline_min_distance(obstacles, wps) >= 0.3 - 0.025


def test_closed_maze_is_no_path() -> None:
    with pytest.raises(PlanningError) as err:
        plan_path(MAZE_BOUNDS, maze(closed=True), MAZE_START, MAZE_GOAL, CLEARANCE, RES)
    assert err.value.code == "no_path" and err.value.status_code == 422
    assert err.value.field == "goal" and "no collision-free path" in err.value.message
    assert isinstance(err.value, InvalidInput)


def test_gap_narrower_than_twice_the_clearance_is_closed() -> None:
    # two walls leaving a 0.4 m gap: open for clearance 0.15, closed for 0.25
    walls = [Box((2.0, 0.9), (0.2, 1.8)), Box((2.0, 3.1), (0.2, 1.8))]
    plan_path((0, 0, 4, 4), walls, (1, 2), (3, 2), 0.15, 0.025)
    with pytest.raises(PlanningError):
        plan_path((0, 0, 4, 4), walls, (1, 2), (3, 2), 0.25, 0.025)


@pytest.mark.parametrize(
    ("start", "goal", "field", "words"),
    [
        ((2.0, 1.0), MAZE_GOAL, "start", "inside obstacles[0]"),
        ((1.0, 1.0), (4.05, 3.0), "goal", "inside obstacles[1]"),
        ((1.82, 1.0), MAZE_GOAL, "start", "less than the clearance"),
        ((-1.0, 1.0), MAZE_GOAL, "start", "outside the bounds"),
        ((0.1, 1.0), MAZE_GOAL, "start", "map boundary"),
    ],
)
def test_bad_end_points_name_the_field(
    start: tuple[float, float], goal: tuple[float, float], field: str, words: str
) -> None:
    with pytest.raises(PlanningError) as err:
        plan_path(MAZE_BOUNDS, maze(), start, goal, CLEARANCE, RES)
    assert err.value.field == field and words in err.value.message


def test_grid_cap_names_the_resolution() -> None:
    with pytest.raises(InvalidInput) as err:
        plan_path((0, 0, 100, 100), [], (1, 1), (99, 99), 0.2, 0.01, max_cells=1_000_000)
    assert err.value.field == "resolution" and "at least" in err.value.message


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"bounds": (0, 0, -1, 1)}, "bounds"),
        ({"bounds": (0, 0, 1)}, "bounds"),
        ({"clearance": -0.1}, "clearance"),
        ({"resolution": 0.0}, "resolution"),
        ({"start": (np.nan, 1.0)}, "start"),
    ],
)
def test_malformed_arguments(kwargs: dict, field: str) -> None:
    args = {"bounds": MAZE_BOUNDS, "obstacles": [], "start": MAZE_START, "goal": MAZE_GOAL,
            "clearance": 0.2, "resolution": 0.1, **kwargs}
    with pytest.raises(InvalidInput) as err:
        plan_path(**args)
    assert err.value.field == field


def test_end_point_near_an_obstacle_snaps_to_a_free_cell() -> None:
    # exactly clear of the circle by the clearance, but its cell centre is inside the
    # inflated set: the search still starts next to it and the path begins at the point
    c = Circle((2.0, 2.0), 0.5)
    start = (2.0 - 0.5 - 0.3 - 1e-6, 2.0)
    wps, _ = plan_path((0, 0, 4, 4), [c], start, (3.5, 3.5), 0.3, 0.1)
    np.testing.assert_allclose(wps[0], start)
    assert polyline_min_distance([c], wps) >= 0.3 - 0.05


def test_large_map_completes() -> None:
    """Performance sanity (no timing assert): 20 m x 20 m at 5 cm = 160k cells, 200 obstacles."""
    rng = np.random.default_rng(3)
    obstacles: list[Obstacle] = [Circle((float(x), float(y)), float(r)) for x, y, r in
                 zip(rng.uniform(1, 19, 120), rng.uniform(1, 19, 120), rng.uniform(0.1, 0.5, 120),
                     strict=True)]
    obstacles += [Box((float(x), float(y)), (1.0, 0.2), float(a)) for x, y, a in
                  zip(rng.uniform(1, 19, 80), rng.uniform(1, 19, 80), rng.uniform(0, 3, 80),
                      strict=True)]
    wps, length = plan_path((0, 0, 20, 20), obstacles, (0.3, 0.3), (19.7, 19.7), 0.25, 0.05)
    assert length >= np.hypot(19.4, 19.4) - 1e-9
    assert polyline_min_distance(obstacles, wps, step=0.01) >= 0.25 - 0.025


def test_a_passage_narrower_than_the_grid_is_found_by_refining() -> None:
    # A 46 cm gap with 0.213 m clearance leaves a 3.4 cm free band: no 5 cm cell centre lies in
    # it at the requested resolution, so the planner must refine the grid to find the path.
    # Gap y in [1.217, 1.677]: free band [1.430, 1.464] holds no cell centre (x.x25 / x.x75).
    walls: list[Obstacle] = [Box((2.0, 0.6085), (0.4, 1.217)), Box((2.0, 2.3385), (0.4, 1.323))]
    waypoints, _ = plan_path((0, 0, 4, 3), walls, (0.5, 1.447), (3.5, 1.447), 0.213, 0.05)
    assert polyline_min_distance(walls, waypoints) >= 0.213 - 0.05 / 8


# a corridor y in [0, 0.6] between two walls, 4 m long
CORRIDOR = [Box((2.0, -0.05), (4.0, 0.1)), Box((2.0, 0.65), (4.0, 0.1))]


def _segment_min_distance(obstacles: Sequence[Obstacle], a: np.ndarray, b: np.ndarray) -> float:
    return polyline_min_distance(obstacles, np.vstack([a, b]))


def test_a_start_closer_than_the_clearance_escapes_away_from_the_wall() -> None:
    """The robot 0.1 m from the lower wall, clearance 0.2: refused without the escape; with it
    the path starts at the pose, its first segment never comes closer than 0.1 m, and from the
    first cell on it keeps the clearance."""
    start, goal = (0.5, 0.1), (3.5, 0.3)
    with pytest.raises(PlanningError) as err:
        plan_path((0, -0.1, 4, 0.7), CORRIDOR, start, goal, 0.2, 0.05)
    assert err.value.field == "start"
    wps, length = plan_path((0, -0.1, 4, 0.7), CORRIDOR, start, goal, 0.2, 0.05,
                            escape_start=True)
    np.testing.assert_allclose(wps[0], start)
    np.testing.assert_allclose(wps[-1], goal)
    assert _segment_min_distance(CORRIDOR, wps[0], wps[1]) >= 0.1 - 1e-6
    assert polyline_min_distance(CORRIDOR, wps[1:]) >= 0.2 - 1e-6
    assert wps[1][1] >= 0.2 - 1e-9  # the first segment leads away from the wall
    assert length <= 3.2  # and then on to the goal, no detour


def test_start_escape_still_refuses_a_start_inside_or_boxed_in() -> None:
    with pytest.raises(PlanningError) as err:  # inside a wall
        plan_path((0, -0.1, 4, 0.7), CORRIDOR, (0.5, -0.02), (3.5, 0.3), 0.2, 0.05,
                  escape_start=True)
    assert err.value.field == "start"
    # a 0.3 m wide, 4 m long pocket with clearance 0.2: no free cell near, nothing to escape to
    pocket = [Box((2.0, -0.05), (4.0, 0.1)), Box((2.0, 0.35), (4.0, 0.1))]
    with pytest.raises(PlanningError) as err:
        plan_path((0, -0.1, 6, 2), pocket, (0.5, 0.1), (5.0, 1.0), 0.2, 0.05,
                  escape_start=True)
    assert err.value.field == "start" and "no free cell" in err.value.message
    # the same pocket, the robot at its mouth: it escapes into the open
    wps, _ = plan_path((0, -0.1, 6, 2), pocket, (3.9, 0.1), (5.0, 1.0), 0.2, 0.05,
                       escape_start=True)
    np.testing.assert_allclose(wps[0], (3.9, 0.1))
