"""Seeded scenario families: maps nobody tuned for (``koopnav-sim gen-scenarios``, issue 13).

Every map is a closed world: its **free space is a union of axis-aligned rectangles** (rooms,
corridor legs, doors, maze cells and the openings between them) inside an outer wall of
thickness :data:`WALL`; everything else inside the bounds is wall, written as boxes of the
MPC API's shape (:func:`walls_from_free`). Pillar fields add circles in a room. Families
(:data:`FAMILIES`), each drawn from its own ranges (:data:`RANGES`, metres):

* ``pillars``: a room with a field of circular pillars of random radius; every gap (pillar to
  pillar, pillar to wall) is at least the map's drawn spacing ``gap``;
* ``slalom``: a corridor with half walls alternately from either side; each leaves a ``gap``
  to the opposite wall, at a random pitch;
* ``lz``: a start room, an L (one turn, left or right) or Z (two turns) corridor of width
  ``width`` (down to 0.55 m), a goal room;
* ``maze``: a random perfect maze (depth-first backtracker) on a grid of square cells;
  neighbouring cells open through a gap of random width;
* ``doors``: a hall cut by walls across it, each with one narrow door at a random place.

Every passage of a map is at least its family's minimum width (:data:`MIN_WIDTH`, 0.55 m: the
paper's narrow corridor) and at most its maximum: no sliver narrower than that exists between
two obstacles (the tests measure it on the obstacles, not on our design numbers). Start and goal
are small regions in open space, valid under :func:`sim_client.nav.scenarios.validate` (clear of
the walls by the footprint's circumscribed radius); the start heading is drawn within 0.3 rad of
the way out of the start room.

A generated map is kept only when it validates and is **solvable**: :func:`grid_path_length`
finds a path on an occupancy grid whose free cells are at least ``clearance`` from every
obstacle and from the bounds (default :data:`SOLVE_CLEARANCE`: the default footprint's half
width plus :data:`SOLVE_MARGIN` = 0.03 m, at least the default safety margin
``sim_client.g1.constants.DEFAULT_MARGIN``, so the MPC can keep its margin along it; the
session's A* tries wider clearances first and the half width last, ``PATH_CLEARANCE_EXTRA``).
Otherwise the generator draws again from the same stream (bounded, :data:`MAX_TRIES`). The
time limit is ``2 x path length / speed + 10 s``.

Deterministic: map ``seed`` of a family is a function of (family, seed) only
(``numpy.random.default_rng([family index, seed])``). Pure: numpy and the scenario module, no
I/O except :func:`write_family`.
"""

from __future__ import annotations

import heapq
import itertools
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from sim_client.g1 import constants as C
from sim_client.nav.scenarios import (
    FOOTPRINTS,
    Scenario,
    ScenarioError,
    half_width,
    min_signed_distance,
    validate,
)

FAMILIES: tuple[str, ...] = ("pillars", "slalom", "lz", "maze", "doors")
#: wall thickness (m) of outer walls, half walls and door walls
WALL = 0.1
#: the narrowest passage any family makes (m): the paper's 55 cm corridor
MIN_WIDTH = 0.55
#: the footprint a generated map names (its start/goal regions are clear of it): the CLIs'
FOOTPRINT = C.DEFAULT_FOOTPRINT
#: safety margin (m) the solvability check adds to the footprint's half width: 0.03 m, the CLIs'
#: default when the families were drawn (issue 13), kept so that a family's maps stay the same
#: maps; it is at least the CLIs' default margin (checked below), so every map stays solvable
SOLVE_MARGIN = 0.03
assert SOLVE_MARGIN >= C.DEFAULT_MARGIN
#: occupancy grid cell (m) of the solvability check
GRID = 0.025
#: draws per map before giving up (a family's ranges make almost every draw solvable)
MAX_TRIES = 50

#: per family: the passage widths it draws (min, max), m
RANGES: dict[str, tuple[float, float]] = {
    "pillars": (MIN_WIDTH, 0.9),
    "slalom": (MIN_WIDTH, 0.85),
    "lz": (MIN_WIDTH, 0.9),
    "maze": (0.7, 1.25),
    "doors": (MIN_WIDTH, 0.8),
}

Rect = tuple[float, float, float, float]  # x0, y0, x1, y1


def solve_clearance(footprint: str = FOOTPRINT, margin: float = SOLVE_MARGIN) -> float:
    """The solvability check's clearance: ``half_width(footprint) + margin`` (m)."""
    return half_width(list(FOOTPRINTS[footprint]())) + margin


SOLVE_CLEARANCE = solve_clearance()


# --- geometry helpers -------------------------------------------------------------------------


def box(x0: float, y0: float, x1: float, y1: float) -> dict[str, Any]:
    """An axis-aligned box obstacle from its corners (the MPC API's centre/size form)."""
    # 6 decimals: boxes that share an edge still share it after the centre/size round trip
    return {"type": "box", "center": [round((x0 + x1) / 2, 6), round((y0 + y1) / 2, 6)],
            "size": [round(x1 - x0, 6), round(y1 - y0, 6)], "yaw": 0.0}


def walls_from_free(free: list[Rect], bounds: Rect) -> list[dict[str, Any]]:
    """Boxes covering ``bounds`` minus the union of the ``free`` rectangles.

    On the grid of every rectangle edge coordinate (coordinate compression), a cell is free
    when its centre lies in some free rectangle; blocked cells are merged into maximal runs
    along x per row, then runs with the same x extent in consecutive rows into one box. The
    boxes tile the blocked set exactly (no overlap, no gap), so the walls the robot meets are
    exactly the complement of the free space.
    """
    # on a 0.1 mm grid, so that nearly equal edges coincide (no sub-millimetre slivers)
    free = [(round(r[0], 4), round(r[1], 4), round(r[2], 4), round(r[3], 4)) for r in free]
    bounds = (round(bounds[0], 4), round(bounds[1], 4), round(bounds[2], 4), round(bounds[3], 4))
    xs = sorted({v for r in free for v in (r[0], r[2])} | {bounds[0], bounds[2]})
    ys = sorted({v for r in free for v in (r[1], r[3])} | {bounds[1], bounds[3]})
    xs = [x for x in xs if bounds[0] <= x <= bounds[2]]
    ys = [y for y in ys if bounds[1] <= y <= bounds[3]]
    cx = [(a + b) / 2 for a, b in itertools.pairwise(xs)]
    cy = [(a + b) / 2 for a, b in itertools.pairwise(ys)]
    blocked = [[not any(r[0] <= x <= r[2] and r[1] <= y <= r[3] for r in free) for x in cx]
               for y in cy]
    runs: list[list[tuple[int, int]]] = []  # per row: (i0, i1) blocked x-runs
    for row in blocked:
        row_runs, i = [], 0
        while i < len(row):
            if row[i]:
                j = i
                while j + 1 < len(row) and row[j + 1]:
                    j += 1
                row_runs.append((i, j))
                i = j + 1
            else:
                i += 1
        runs.append(row_runs)
    out: list[dict[str, Any]] = []
    open_: dict[tuple[int, int], int] = {}  # run -> first row
    for j in range(len(runs) + 1):
        here = set(runs[j]) if j < len(runs) else set()
        for run, j0 in list(open_.items()):
            if run not in here:
                out.append(box(xs[run[0]], ys[j0], xs[run[1] + 1], ys[j]))
                del open_[run]
        for run in here:
            open_.setdefault(run, j)
    return out


def grid_path_length(bounds: Rect, obstacles: list[dict[str, Any]], start: tuple[float, float],
                     goal: tuple[float, float], clearance: float, res: float = GRID
                     ) -> float | None:
    """Length (m) of the shortest 8-connected grid path from ``start`` to ``goal`` whose cells
    are all at least ``clearance`` from every obstacle and the bounds; None when there is none.

    The configuration-space test of ``service.planning.astar`` (a disc of radius ``clearance``
    at a free cell centre touches nothing), re-implemented here because sim_client never
    imports the service; the tests check it against the service's planner. Diagonal moves need
    both orthogonal neighbours free (no corner cutting). Dijkstra on at most a few 10^4 cells.
    """
    x0, y0, x1, y1 = bounds
    nx, ny = max(1, int((x1 - x0) / res)), max(1, int((y1 - y0) / res))
    gx = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
    gy = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    X, Y = np.meshgrid(gx, gy)
    pts = np.stack([X.ravel(), Y.ravel()], axis=1)
    sd = min_signed_distance(pts, obstacles)
    edge = np.minimum.reduce([pts[:, 0] - x0, x1 - pts[:, 0], pts[:, 1] - y0, y1 - pts[:, 1]])
    free = (np.minimum(sd, edge) >= clearance).reshape(ny, nx)

    def cell(p: tuple[float, float]) -> tuple[int, int]:
        return (min(ny - 1, max(0, int((p[1] - y0) / (y1 - y0) * ny))),
                min(nx - 1, max(0, int((p[0] - x0) / (x1 - x0) * nx))))

    s, g = cell(start), cell(goal)
    if not (free[s] and free[g]):
        return None
    step = (x1 - x0) / nx
    dist = {s: 0.0}
    heap = [(0.0, s)]
    moves = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj]
    while heap:  # bounded: each cell is settled once
        d, (i, j) = heapq.heappop(heap)
        if (i, j) == g:
            return d * step
        if d > dist.get((i, j), math.inf):
            continue
        for di, dj in moves:
            a, b = i + di, j + dj
            if not (0 <= a < ny and 0 <= b < nx and free[a, b]):
                continue
            if di and dj and not (free[i + di, j] and free[i, j + dj]):
                continue
            nd = d + (math.sqrt(2.0) if di and dj else 1.0)
            if nd < dist.get((a, b), math.inf):
                dist[(a, b)] = nd
                heapq.heappush(heap, (nd, (a, b)))
    return None


def _region(x: float, y: float, half: float = 0.1) -> list[float]:
    return [round(x - half, 4), round(y - half, 4), round(x + half, 4), round(y + half, 4)]


def _bbox(rects: list[Rect]) -> Rect:
    return (min(r[0] for r in rects) - WALL, min(r[1] for r in rects) - WALL,
            max(r[2] for r in rects) + WALL, max(r[3] for r in rects) + WALL)


# --- the families (each: rng -> the scenario's layout fields and its drawn widths) ------------

Layout = dict[str, Any]

#: start/goal room side (m): its centre is 0.6 m from its walls, more than the measured
#: footprint's circumscribed radius (0.449 m) plus the region's half size (0.1 m)
ROOM = 1.2


def _room(cx: float, cy: float) -> Rect:
    return (cx - ROOM / 2, cy - ROOM / 2, cx + ROOM / 2, cy + ROOM / 2)


def _closed(free: list[Rect], start: tuple[float, float], goal: tuple[float, float],
            yaw: float, widths: list[float], params: dict[str, Any],
            extra: list[dict[str, Any]] | None = None, half: float = 0.1) -> Layout:
    b = _bbox(free)
    return {"bounds": [round(v, 4) for v in b],
            "obstacles": walls_from_free(free, b) + (extra or []),
            "start": {"region": _region(*start, half), "yaw": [round(yaw - 0.3, 4),
                                                                round(yaw + 0.3, 4)]},
            "goal": {"region": _region(*goal, half)},
            "widths": [round(w, 4) for w in widths], "params": params}


def pillars(rng: np.random.Generator) -> Layout:
    """A room ``length`` x ``height`` with a target of 3..8 circular pillars (radius
    0.08..0.25 m; fewer when the spacing leaves no room) in its middle part; every
    pillar-pillar and pillar-wall gap is at least the drawn ``gap``, or the pillar stands
    against the wall."""
    lo, hi = RANGES["pillars"]
    gap = float(rng.uniform(lo, hi))
    length, height = float(rng.uniform(4.5, 6.0)), float(rng.uniform(2.2, 3.2))
    free: list[Rect] = [(0.0, 0.0, length, height)]
    field_x = (1.35, length - 1.35)  # the start/goal strips stay open
    target = int(rng.integers(3, 9))
    placed: list[tuple[float, float, float]] = []
    for _ in range(400):  # bounded rejection sampling
        if len(placed) >= target:
            break
        r = float(rng.uniform(0.08, 0.25))
        x = float(rng.uniform(field_x[0] + r, field_x[1] - r))
        y = float(rng.uniform(0.0, height))
        # a pillar either touches nothing closer than ``gap`` or stands against a wall: one
        # touching a wall (y within r of it) is a wall bump, not a sliver
        wall_gap = min(y - r, height - y - r)
        if not (wall_gap >= gap or -r <= wall_gap <= 0.0):
            continue
        if all(math.hypot(x - px, y - py) - r - pr >= gap for px, py, pr in placed):
            placed.append((x, y, r))
    circles = [{"type": "circle", "center": [round(x, 4), round(y, 4)], "radius": round(r, 4)}
               for x, y, r in placed]
    ym = height / 2
    return _closed(free, (0.7, ym), (length - 0.7, ym), 0.0, [gap],
                   {"length": length, "height": height, "gap": gap, "pillars": len(placed)},
                   extra=circles)


def slalom(rng: np.random.Generator) -> Layout:
    """A corridor of width 1.2..1.4 m with 2..4 half walls, alternately from the bottom and
    the top, each leaving a ``gap`` (family range) to the opposite wall, 1.3..1.8 m apart."""
    lo, hi = RANGES["slalom"]
    height = float(rng.uniform(1.2, 1.4))
    n = int(rng.integers(2, 5))
    first_bottom = bool(rng.integers(2))
    x = 1.4
    half_walls: list[tuple[float, bool, float]] = []
    for k in range(n):
        g = float(rng.uniform(lo, hi))
        half_walls.append((x, (k % 2 == 0) == first_bottom, g))
        x += float(rng.uniform(1.3, 1.8))
    length = half_walls[-1][0] + WALL + 1.4
    free: list[Rect] = []
    # the free space: columns between the half walls, and the gap beside each half wall
    xs = [0.0] + [hx for hx, _, _ in half_walls] + [length]
    for a, b in itertools.pairwise(xs):
        free.append((a + (WALL if a > 0 else 0.0), 0.0, b, height))
    for hx, bottom, g in half_walls:
        free.append((hx, height - g, hx + WALL, height) if bottom else (hx, 0.0, hx + WALL, g))
    ym = height / 2
    return _closed(free, (0.7, ym), (length - 0.7, ym), 0.0, [g for _, _, g in half_walls],
                   {"length": length, "height": height, "half_walls": n})


def lz(rng: np.random.Generator) -> Layout:
    """Start room -> corridor of ``width`` with one turn (L, left or right) or two (Z) ->
    goal room. Legs 1.0..2.0 m between the turns."""
    lo, hi = RANGES["lz"]
    w = float(rng.uniform(lo, hi))
    shape = "L" if rng.integers(2) == 0 else "Z"
    side = 1.0 if rng.integers(2) == 0 else -1.0  # turn left (+y) or right (-y)
    a = float(rng.uniform(1.0, 2.0))
    b = float(rng.uniform(1.0, 2.0))
    s = _room(0.0, 0.0)
    x1 = ROOM / 2 + a  # end of leg 1 (its centre line y = 0): the turn's centre x
    legs: list[Rect] = [(ROOM / 2, -w / 2, x1 + w / 2, w / 2)]
    y2 = side * (w / 2 + b)  # end of leg 2 (vertical, centre line x = x1)
    legs.append((x1 - w / 2, min(0.0, y2), x1 + w / 2, max(0.0, y2)))
    if shape == "L":
        # the goal room above/below the vertical leg's end, entered from its side facing it
        g = (x1, y2 + side * ROOM / 2)
        yaw = 0.0
    else:
        c = float(rng.uniform(1.0, 2.0))
        x3 = x1 + c
        legs.append((x1 - w / 2, y2 - w / 2, x3, y2 + w / 2))
        g = (x3 + ROOM / 2, y2)
        yaw = 0.0
    free = [s, _room(*g), *legs]
    return _closed(free, (0.0, 0.0), g, yaw, [w],
                   {"shape": shape, "turn": "left" if side > 0 else "right", "width": w})


def maze(rng: np.random.Generator) -> Layout:
    """A perfect maze on ``rows`` x ``cols`` square cells of side 1.15..1.35 m (walls
    :data:`WALL` thick): a depth-first backtracker opens walls between neighbours; each opening
    has a random width in the family range (at most the cell's free width). Start in cell
    (0, 0), goal in the cell farthest from it through the maze."""
    lo, hi = RANGES["maze"]
    rows, cols = int(rng.integers(2, 4)), int(rng.integers(3, 5))
    cell = float(rng.uniform(1.15, 1.35))
    inner = cell - WALL

    def rect(i: int, j: int) -> Rect:  # free interior of cell (row i, col j)
        x, y = j * cell + WALL / 2, i * cell + WALL / 2
        return (x, y, x + inner, y + inner)

    seen = {(0, 0)}
    stack = [(0, 0)]
    edges: list[tuple[tuple[int, int], tuple[int, int]]] = []
    while stack:  # bounded: every cell is pushed once
        i, j = stack[-1]
        nbrs = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= i + di < rows and 0 <= j + dj < cols and (i + di, j + dj) not in seen]
        if not nbrs:
            stack.pop()
            continue
        n = nbrs[int(rng.integers(len(nbrs)))]
        seen.add(n)
        edges.append(((i, j), n))
        stack.append(n)
    free = [rect(i, j) for i in range(rows) for j in range(cols)]
    widths = []
    for (i, j), (k, m) in edges:
        o = float(rng.uniform(lo, min(hi, inner)))
        widths.append(o)
        a, b = rect(i, j), rect(k, m)
        if i == k:  # horizontal neighbours: an opening through the vertical wall between
            yc = (a[1] + a[3]) / 2 + float(rng.uniform(-1, 1)) * (inner - o) / 2
            free.append((min(a[2], b[2]), yc - o / 2, max(a[0], b[0]), yc + o / 2))
        else:
            xc = (a[0] + a[2]) / 2 + float(rng.uniform(-1, 1)) * (inner - o) / 2
            free.append((xc - o / 2, min(a[3], b[3]), xc + o / 2, max(a[1], b[1])))
    # the goal: the cell farthest from (0, 0) in the maze's tree
    adj: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for p, q in edges:
        adj.setdefault(p, []).append(q)
        adj.setdefault(q, []).append(p)
    depth = {(0, 0): 0}
    todo = [(0, 0)]
    while todo:
        p = todo.pop()
        for q in adj.get(p, []):
            if q not in depth:
                depth[q] = depth[p] + 1
                todo.append(q)
    far = max(depth, key=lambda c: (depth[c], c))
    g = rect(*far)
    s = rect(0, 0)
    first = adj[(0, 0)][0]
    yaw = 0.0 if first[0] == 0 else math.pi / 2
    return _closed(free, ((s[0] + s[2]) / 2, (s[1] + s[3]) / 2),
                   ((g[0] + g[2]) / 2, (g[1] + g[3]) / 2), yaw, widths,
                   {"rows": rows, "cols": cols, "cell": cell, "goal_cell": list(far)},
                   half=0.05)


def doors(rng: np.random.Generator) -> Layout:
    """A hall of height 2.0..3.0 m cut by 1..3 walls across it (0.1..0.2 m thick, 1.3..2.0 m
    apart), each with one door of ``width`` (family range) at a random height, at least
    0.2 m of wall on either side."""
    lo, hi = RANGES["doors"]
    height = float(rng.uniform(2.0, 3.0))
    n = int(rng.integers(1, 4))
    x = 1.3
    free: list[Rect] = []
    widths = []
    prev = 0.0
    for _ in range(n):
        t = float(rng.uniform(0.1, 0.2))
        d = float(rng.uniform(lo, hi))
        yc = float(rng.uniform(0.2 + d / 2, height - 0.2 - d / 2))
        free.append((prev, 0.0, x, height))
        free.append((x, yc - d / 2, x + t, yc + d / 2))
        widths.append(d)
        prev = x + t
        x = prev + float(rng.uniform(1.3, 2.0))
    length = prev + 1.3
    free.append((prev, 0.0, length, height))
    ym = height / 2
    return _closed(free, (0.7, ym), (length - 0.7, ym), 0.0, widths,
                   {"length": length, "height": height, "doors": n})


BUILDERS: dict[str, Callable[[np.random.Generator], Layout]] = {
    "pillars": pillars, "slalom": slalom, "lz": lz, "maze": maze, "doors": doors}
assert tuple(BUILDERS) == FAMILIES

#: MPC speed (m/s) per family: the paper's 0.5 m/s, 0.4 m/s in the mazes as in its mazes
SPEED = {"pillars": 0.5, "slalom": 0.5, "lz": 0.5, "maze": 0.4, "doors": 0.5}


def generate(family: str, seed: int, clearance: float = SOLVE_CLEARANCE) -> dict[str, Any]:
    """Map ``seed`` of ``family`` as a scenario dict (valid and solvable, see the module
    docstring); :class:`ScenarioError` for an unknown family or when :data:`MAX_TRIES` draws
    give no solvable map."""
    if family not in BUILDERS:
        raise ScenarioError(f"unknown family {family!r} (one of {', '.join(FAMILIES)})")
    if seed < 0:
        raise ScenarioError(f"seed: expected >= 0, got {seed}")
    rng = np.random.default_rng([FAMILIES.index(family), seed])
    name = f"{family}_{seed:04d}"
    problems: list[str] = []
    for attempt in range(MAX_TRIES):
        lay = BUILDERS[family](rng)
        widths, params = lay.pop("widths"), lay.pop("params")
        s, g = lay["start"]["region"], lay["goal"]["region"]
        start, goal = ((s[0] + s[2]) / 2, (s[1] + s[3]) / 2), ((g[0] + g[2]) / 2,
                                                                (g[1] + g[3]) / 2)
        length = grid_path_length(tuple(lay["bounds"]),
                                  lay["obstacles"], start, goal, clearance)
        if length is None:
            problems.append(f"draw {attempt}: no path at clearance {clearance:.3f} m")
            continue
        speed = SPEED[family]
        data = {"name": name,
                "description": f"generated {family} map, seed {seed} "
                               f"(widths {min(widths):.2f}..{max(widths):.2f} m)",
                **lay, "time_limit_s": float(math.ceil(2.0 * length / speed + 10.0)),
                "footprint": FOOTPRINT, "goal_tolerance": 0.2, "speed": speed, "horizon": 8,
                "wall_height": 1.2,
                "generator": {"family": family, "seed": seed, "attempt": attempt,
                              "widths": widths, "min_width": min(widths),
                              "path_length": round(length, 3), "clearance": clearance,
                              **params}}
        try:
            validate(data, name)
        except ScenarioError as exc:
            problems.append(f"draw {attempt}: {exc}")
            continue
        return data
    raise ScenarioError(f"{name}: no valid solvable map in {MAX_TRIES} draws: "
                        + "; ".join(problems[-3:]))


def family(name: str, count: int, seed0: int = 0) -> list[Scenario]:
    """Maps ``seed0 .. seed0 + count - 1`` of family ``name``, validated."""
    return [validate(generate(name, seed0 + i), f"{name}_{seed0 + i:04d}")
            for i in range(count)]


def write_family(name: str, count: int, out: str | os.PathLike[str], seed0: int = 0
                 ) -> list[Path]:
    """Write maps ``seed0 ..`` of family ``name`` to ``out/<family>_<seed>.json`` (a file that
    already holds the same map is left alone); the paths."""
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(count):
        data = generate(name, seed0 + i)
        p = d / f"{data['name']}.json"
        text = json.dumps(data, indent=1) + "\n"
        # an unchanged map keeps its file (and time stamp): bench-nav reuses an episode only
        # when its summary is newer than its map
        if not (p.is_file() and p.read_text(encoding="utf-8") == text):
            p.write_text(text, encoding="utf-8")
        paths.append(p)
    return paths
