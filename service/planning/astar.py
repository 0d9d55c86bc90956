"""A* waypoints on an occupancy grid inflated by a clearance (``POST /v1/plan``).

1. Grid: square cells of side ``resolution`` over ``bounds``; a cell is blocked when the signed
   distance (``service.geometry``) from its centre to some obstacle is below ``clearance``, or
   when its centre is closer than ``clearance`` to the map boundary. Blocking the centres of the
   inflated set is the configuration-space trick: a disc of radius ``clearance`` placed at a free
   centre touches nothing.
2. Search: A* over cell centres, 8-connected (unit and sqrt(2) steps), diagonal moves only when
   both orthogonal neighbours are free (no corner cutting), octile-distance heuristic (admissible
   and consistent on this graph, so the first time the goal is popped its path is shortest).
3. Shortening: the grid path's turning points are thinned greedily, from each kept point to the
   farthest later one that is in line of sight. Line of sight is *exact*: the segment's true
   distance to every obstacle (point-to-segment for circles, segment-to-segment against the
   edges of boxes, polygons and segments) must be >= ``clearance``, so every shortcut keeps the
   clearance everywhere along it, not only at samples.
4. Start escape (``escape_start``, what sessions use: their start is the robot's pose, and a
   re-plan from a pose that came closer to a wall than the clearance must not end the episode):
   a start outside every obstacle but within ``clearance`` of one (or of the boundary) is joined
   to the nearest free cell by a straight segment that keeps at least the start's own distance
   to every obstacle (exact line of sight at that distance), i.e. the path first moves away.

Pure numpy (plus ``heapq``); no fastapi, no pydantic, no I/O.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence

import numpy as np

from service.arrays import BoolArray, FloatArray
from service.errors import InvalidInput, PlanningError
from service.geometry import (
    MAX_COORDINATE,
    Box,
    Circle,
    Obstacle,
    Polygon,
    Segment,
    box_vertices,
    signed_distance,
    vertex_count,
)

__all__ = ["plan_path"]

#: octile constant: a diagonal step saves (2 - sqrt 2) over two orthogonal ones
_SQRT2 = math.sqrt(2.0)
#: candidate end points tested per vectorised line-of-sight batch
_LOS_CHUNK = 128
#: elements of one (points x edges) temporary array: distances are evaluated in blocks of at
#: most this many point-edge pairs, so memory stays ~16 MiB per temporary whatever the request
_PAIR_BLOCK = 1 << 20
#: default cap on point-edge distance evaluations of one occupancy grid (see ``plan_path``)
DEFAULT_MAX_WORK = 5e7


def _grid_shape(box: tuple[float, float, float, float], res: float,
                max_cells: int) -> tuple[int, int]:
    """Cells (nx, ny) of a ``res`` grid over ``box``; ``InvalidInput`` (field ``resolution``)
    above ``max_cells``, checked before anything is allocated."""
    xmin, ymin, xmax, ymax = box
    # In floats first: (xmax - xmin) / 5e-324 is inf, and ceil(inf) raises.
    fx, fy = (xmax - xmin) / res, (ymax - ymin) / res
    if not (math.isfinite(fx) and math.isfinite(fy)) or fx * fy > 4.0 * max_cells:
        fx = fy = math.inf
    nx = max(1, math.ceil(fx - 1e-9)) if math.isfinite(fx) else max_cells + 1
    ny = max(1, math.ceil(fy - 1e-9)) if math.isfinite(fy) else max_cells + 1
    if nx * ny > max_cells:
        finest = math.sqrt((xmax - xmin) * (ymax - ymin) / max_cells)
        size = f"a {nx} x {ny} grid ({nx * ny} cells)" if math.isfinite(fx) else "the grid"
        raise InvalidInput(
            f"{size} exceeds the cap of {max_cells} cells; "
            f"use a resolution of at least {finest:.4g} m for these bounds",
            field="resolution",
        )
    return nx, ny


def plan_path(
    bounds: Sequence[float],
    obstacles: Sequence[Obstacle],
    start: Sequence[float],
    goal: Sequence[float],
    clearance: float,
    resolution: float,
    *,
    max_cells: int = 1_000_000,
    max_work: float = DEFAULT_MAX_WORK,
    escape_start: bool = False,
) -> tuple[FloatArray, float]:
    """Shortest-ish collision-free polyline from ``start`` to ``goal``.

    Returns ``(waypoints, length)``: waypoints (K, 2) world frame, K >= 2, the first exactly
    ``start`` and the last exactly ``goal``; ``length`` is the polyline's length in metres.

    Raises ``InvalidInput`` for malformed arguments (``bounds``, ``clearance``, ``resolution``,
    including a grid above ``max_cells``) and ``PlanningError`` (field ``start`` / ``goal``) when
    an end point is outside the bounds, inside an obstacle or within ``clearance`` of one, or when
    no path exists.

    Cost is bounded before anything is allocated: the grid has at most ``max_cells`` cells, and
    building it evaluates at most ``max_work`` point-to-edge distances (each obstacle is
    evaluated on the cells of its bounding box grown by ``clearance``, once per edge; a circle
    counts one edge). Beyond either, ``InvalidInput`` names ``resolution`` or the obstacle
    that costs most (``obstacles[3]``). Grid refinement stays within both caps.

    ``escape_start``: a start closer than ``clearance`` to an obstacle or the boundary (but
    outside them) is no error: the path's first segment leads from it to the nearest free grid
    cell without coming closer to any obstacle than the start is (module docstring, step 4).
    """
    xmin, ymin, xmax, ymax = _check_bounds(bounds)
    c = _check_scalar(clearance, "clearance", allow_zero=True)
    res = _check_scalar(resolution, "resolution", allow_zero=False)
    obstacles = tuple(obstacles)
    p_start = _check_point(start, "start", obstacles, (xmin, ymin, xmax, ymax),
                           0.0 if escape_start else c)
    # the start's own clearance, below c only with escape_start
    start_clear = (min(c, _clearance(p_start, obstacles, (xmin, ymin, xmax, ymax)))
                   if escape_start else None)
    p_goal = _check_point(goal, "goal", obstacles, (xmin, ymin, xmax, ymax), c)

    nx, ny = _grid_shape((xmin, ymin, xmax, ymax), res, max_cells)
    box = (xmin, ymin, xmax, ymax)
    work, worst = occupancy_work(obstacles, box, c, res, nx, ny)
    if work > max_work:
        raise InvalidInput(
            f"building the grid would take {work:.3g} point-edge distance evaluations, above "
            f"the cap of {max_work:.3g} (KOOPNAV_MAX_PLAN_WORK); obstacles[{worst}] costs most: "
            "use fewer vertices, a coarser resolution or smaller bounds",
            field=f"obstacles[{worst}]" if worst >= 0 else "resolution",
        )

    origin = np.array([xmin, ymin])
    cells, res = _search_refining(obstacles, box, c, res, (max_cells, max_work),
                                  p_start, p_goal, start_clear)
    centres = origin + (np.asarray(cells, dtype=np.float64)[:, ::-1] + 0.5) * res  # (ix, iy)
    pts = np.vstack([p_start, _turning_points(centres), p_goal])
    waypoints = _shorten(pts, obstacles, c)
    length = float(np.sum(np.linalg.norm(np.diff(waypoints, axis=0), axis=1)))
    return waypoints, length


def _search_refining(
    obstacles: tuple[Obstacle, ...],
    box: tuple[float, float, float, float],
    c: float,
    res: float,
    caps: tuple[int, float],
    p_start: FloatArray,
    p_goal: FloatArray,
    start_clear: float | None = None,
) -> tuple[list[tuple[int, int]], float]:
    """A* cells from start to goal and the resolution they are on.

    A passage narrower than the grid can hide between cell centres (a 46 cm gap with 0.213 m
    clearance leaves a 3.4 cm free band). When the grid finds no path, the grid is refined
    (halving the resolution) while it stays small and within the work cap (``caps`` = max
    cells, max point-edge evaluations); only then is there really no path.
    """
    xmin, ymin, xmax, ymax = box
    origin = np.array([xmin, ymin])
    r = res
    while True:
        mx = max(1, math.ceil((xmax - xmin) / r - 1e-9))
        my = max(1, math.ceil((ymax - ymin) / r - 1e-9))
        blocked = _occupancy(obstacles, box, c, r, mx, my)
        try:
            if start_clear is not None and start_clear < c:
                s_cell = _escape_cell(p_start, blocked, origin, r, obstacles, c, start_clear)
            else:
                s_cell = _entry_cell(p_start, "start", blocked, origin, r, obstacles, c)
            g_cell = _entry_cell(p_goal, "goal", blocked, origin, r, obstacles, c)
            cells = _astar(blocked, s_cell, g_cell)
        except PlanningError:
            cells = None
            if not _can_refine(r, res, box, caps, obstacles, c):
                raise
        if cells is not None:
            return cells, r
        if not _can_refine(r, res, box, caps, obstacles, c):
            raise PlanningError(
                f"no collision-free path from start to goal with clearance {c:g} m (grid refined "
                f"from {res:g} m to {r:g} m): the goal is not reachable from the start (closed "
                "off by obstacles or passages narrower than twice the clearance)",
                field="goal",
            )
        r /= 2.0


#: refinement stops at resolution / 2**MAX_REFINE or when the grid would exceed this many cells
MAX_REFINE = 3
REFINE_MAX_CELLS = 250_000


def _can_refine(r: float, res: float, bounds: tuple[float, float, float, float],
                caps: tuple[int, float], obstacles: tuple[Obstacle, ...], c: float) -> bool:
    finer = r / 2.0
    mx = math.ceil((bounds[2] - bounds[0]) / finer)
    my = math.ceil((bounds[3] - bounds[1]) / finer)
    if finer < res / 2**MAX_REFINE or mx * my > min(caps[0], REFINE_MAX_CELLS):
        return False
    return occupancy_work(obstacles, bounds, c, finer, mx, my)[0] <= caps[1]


# ---------------------------------------------------------------- argument checks


def _check_bounds(bounds: Sequence[float]) -> tuple[float, float, float, float]:
    b = np.asarray(bounds, dtype=np.float64).ravel()
    if b.shape != (4,) or not np.all(np.isfinite(b)):
        raise InvalidInput("bounds must be 4 finite numbers [xmin, ymin, xmax, ymax]",
                           field="bounds")
    if np.any(np.abs(b) > MAX_COORDINATE):
        raise InvalidInput(f"bounds must be within +-{MAX_COORDINATE:g} m", field="bounds")
    if not (b[0] < b[2] and b[1] < b[3]):
        raise InvalidInput("bounds must satisfy xmin < xmax and ymin < ymax", field="bounds")
    return float(b[0]), float(b[1]), float(b[2]), float(b[3])


def _check_scalar(v: float, field: str, *, allow_zero: bool) -> float:
    x = float(v)
    if not math.isfinite(x) or x < 0 or (x == 0 and not allow_zero) or x > MAX_COORDINATE:
        raise InvalidInput(f"{field} must be a finite number {'>=' if allow_zero else '>'} 0 "
                           f"and <= {MAX_COORDINATE:g}", field=field)
    return x


def _check_point(
    p: Sequence[float],
    field: str,
    obstacles: tuple[Obstacle, ...],
    bounds: tuple[float, float, float, float],
    c: float,
) -> FloatArray:
    q = np.asarray(p, dtype=np.float64).ravel()
    if q.shape != (2,) or not np.all(np.isfinite(q)):
        raise InvalidInput(f"{field} must be 2 finite numbers [x, y]", field=field)
    xmin, ymin, xmax, ymax = bounds
    x, y = float(q[0]), float(q[1])
    if not (xmin <= x <= xmax and ymin <= y <= ymax):
        raise PlanningError(f"{field} ({x:g}, {y:g}) lies outside the bounds", field=field)
    edge = min(x - xmin, xmax - x, y - ymin, ymax - y)
    if edge < c:
        raise PlanningError(
            f"{field} ({x:g}, {y:g}) is {edge:.3g} m from the map boundary, less than the "
            f"clearance {c:g} m",
            field=field,
        )
    for i, obs in enumerate(obstacles):
        d = float(signed_distance(obs, q[None])[0])
        if d < 0:
            raise PlanningError(f"{field} ({x:g}, {y:g}) lies inside obstacles[{i}]", field=field)
        if d < c:
            raise PlanningError(
                f"{field} ({x:g}, {y:g}) is {d:.3g} m from obstacles[{i}], less than the "
                f"clearance {c:g} m",
                field=field,
            )
    return q


# ---------------------------------------------------------------- occupancy grid


def _aabb(obs: Obstacle) -> tuple[float, float, float, float]:
    """Axis-aligned bounding box (xmin, ymin, xmax, ymax) of a shape."""
    if isinstance(obs, Circle):
        (cx, cy), r = obs.center, obs.radius
        return cx - r, cy - r, cx + r, cy + r
    if isinstance(obs, Box):
        v = box_vertices(obs)
    elif isinstance(obs, Polygon):
        v = np.asarray(obs.vertices, dtype=np.float64)
    else:
        v = np.asarray([obs.a, obs.b], dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _window(obs: Obstacle, bounds: tuple[float, float, float, float], c: float, res: float,
            nx: int, ny: int) -> tuple[int, int, int, int]:
    """Cell index window (i0, i1, j0, j1) within ``clearance`` of the shape's bounding box."""
    xmin, ymin = bounds[0], bounds[1]
    lo_x, lo_y, hi_x, hi_y = _aabb(obs)
    i0 = max(0, math.floor((lo_x - c - xmin) / res - 0.5))
    i1 = min(nx, math.ceil((hi_x + c - xmin) / res + 0.5))
    j0 = max(0, math.floor((lo_y - c - ymin) / res - 0.5))
    j1 = min(ny, math.ceil((hi_y + c - ymin) / res + 0.5))
    return i0, i1, j0, j1


def occupancy_work(
    obstacles: Sequence[Obstacle],
    bounds: tuple[float, float, float, float],
    c: float,
    res: float,
    nx: int,
    ny: int,
) -> tuple[float, int]:
    """Point-edge distance evaluations :func:`_occupancy` would do on an ``nx`` x ``ny`` grid,
    and the index of the obstacle that costs most (-1 without obstacles); arithmetic only."""
    total, worst, most = 0.0, -1, -1.0
    for k, obs in enumerate(obstacles):
        i0, i1, j0, j1 = _window(obs, bounds, c, res, nx, ny)
        w = float(max(0, i1 - i0) * max(0, j1 - j0) * vertex_count(obs))
        total += w
        if w > most:
            worst, most = k, w
    return total, worst


def _blocked_points(obs: Obstacle, pts: FloatArray, c: float) -> BoolArray:
    """sd(obs, pts) < c, in blocks so the (points x edges) temporaries stay small."""
    step = max(1, _PAIR_BLOCK // vertex_count(obs))
    out = np.empty(pts.shape[0], dtype=bool)
    for k in range(0, pts.shape[0], step):
        out[k:k + step] = signed_distance(obs, pts[k:k + step]) < c
    return out


def _occupancy(
    obstacles: tuple[Obstacle, ...],
    bounds: tuple[float, float, float, float],
    c: float,
    res: float,
    nx: int,
    ny: int,
) -> BoolArray:
    """Blocked cells (ny, nx), indexed [iy, ix].

    Each obstacle is only evaluated on the cells within ``clearance`` of its bounding box: the
    distance to a shape is at least the distance to its bounding box, so every cell outside
    that window is free of it. This keeps the cost proportional to the obstacles' area instead
    of (cells x obstacles).
    """
    xmin, ymin, xmax, ymax = bounds
    xs = xmin + (np.arange(nx) + 0.5) * res
    ys = ymin + (np.arange(ny) + 0.5) * res
    # the clearance from the map boundary (and cells that spill past xmax / ymax)
    bx = (xs - xmin < c) | (xmax - xs < c)
    by = (ys - ymin < c) | (ymax - ys < c)
    blocked = by[:, None] | bx[None, :]
    for obs in obstacles:
        i0, i1, j0, j1 = _window(obs, bounds, c, res, nx, ny)
        if i0 >= i1 or j0 >= j1:
            continue  # entirely outside the map
        gx, gy = np.meshgrid(xs[i0:i1], ys[j0:j1])
        near = _blocked_points(obs, np.column_stack([gx.ravel(), gy.ravel()]), c)
        blocked[j0:j1, i0:i1] |= near.reshape(gx.shape)
    return blocked


def _entry_cell(
    p: FloatArray,
    field: str,
    blocked: BoolArray,
    origin: FloatArray,
    res: float,
    obstacles: tuple[Obstacle, ...],
    c: float,
) -> tuple[int, int]:
    """The grid cell (iy, ix) the search starts / ends in for the exact point ``p``.

    ``p`` itself is clear (checked exactly), but its cell's centre can be blocked when ``p`` is
    within half a cell of the inflated set. Then the nearest free cell within two cells that is
    in exact line of sight of ``p`` is used instead.
    """
    ny, nx = blocked.shape
    ix = min(nx - 1, max(0, int((p[0] - origin[0]) // res)))
    iy = min(ny - 1, max(0, int((p[1] - origin[1]) // res)))
    if not blocked[iy, ix]:
        return iy, ix
    cands = [
        (jy, jx)
        for jy in range(max(0, iy - 2), min(ny, iy + 3))
        for jx in range(max(0, ix - 2), min(nx, ix + 3))
        if not blocked[jy, jx]
    ]
    if cands:
        centres = origin + (np.asarray(cands, dtype=np.float64)[:, ::-1] + 0.5) * res
        order = np.argsort(np.linalg.norm(centres - p, axis=1), kind="stable")
        visible = _visible(p, centres[order], obstacles, c)
        if np.any(visible):
            return cands[int(order[np.argmax(visible)])]
    raise PlanningError(
        f"{field} is too close to obstacles for a grid of resolution {res:g} m (no free cell "
        "next to it); use a finer resolution or move it away",
        field=field,
    )


def _clearance(p: FloatArray, obstacles: tuple[Obstacle, ...],
               bounds: tuple[float, float, float, float]) -> float:
    """The distance of ``p`` to the nearest obstacle or map boundary."""
    xmin, ymin, xmax, ymax = bounds
    edge = min(p[0] - xmin, xmax - p[0], p[1] - ymin, ymax - p[1])
    d = [float(signed_distance(o, p[None])[0]) for o in obstacles]
    return float(min([edge, *d]))


def _escape_cell(
    p: FloatArray,
    blocked: BoolArray,
    origin: FloatArray,
    res: float,
    obstacles: tuple[Obstacle, ...],
    c: float,
    own: float,
) -> tuple[int, int]:
    """The free cell (iy, ix) nearest to a start ``p`` that is only ``own`` < ``c`` from the
    obstacles, among those within ``c`` + 2 cells of it whose segment from ``p`` keeps at least
    ``own`` from every obstacle (exact line of sight at ``own``; the boundary needs no check:
    both ends are inside the map box). PlanningError (field ``start``) when there is none."""
    ny, nx = blocked.shape
    ix = min(nx - 1, max(0, int((p[0] - origin[0]) // res)))
    iy = min(ny - 1, max(0, int((p[1] - origin[1]) // res)))
    reach = c + 2.0 * res
    n = math.ceil(reach / res)
    jy, jx = np.mgrid[max(0, iy - n):min(ny, iy + n + 1), max(0, ix - n):min(nx, ix + n + 1)]
    jy, jx = jy.ravel(), jx.ravel()
    free = ~blocked[jy, jx]
    jy, jx = jy[free], jx[free]
    centres = origin + (np.column_stack([jx, jy]).astype(np.float64) + 0.5) * res
    dist = np.linalg.norm(centres - p, axis=1)
    near = dist <= reach
    order = np.flatnonzero(near)[np.argsort(dist[near], kind="stable")]
    floor = own * (1.0 - 1e-9)
    for lo in range(0, len(order), _LOS_CHUNK):
        idx = order[lo:lo + _LOS_CHUNK]
        vis = _visible(p, centres[idx], obstacles, floor) if floor > 0 else np.zeros(0, bool)
        if np.any(vis):
            k = int(idx[int(np.argmax(vis))])
            return int(jy[k]), int(jx[k])
    raise PlanningError(
        f"start is {own:.3g} m from the obstacles, less than the clearance {c:g} m, and no free "
        f"cell within {reach:.3g} m can be reached from it without coming closer",
        field="start",
    )


# ---------------------------------------------------------------- search


def _astar(
    blocked: BoolArray, start: tuple[int, int], goal: tuple[int, int]
) -> list[tuple[int, int]] | None:
    """Cells (iy, ix) from ``start`` to ``goal`` inclusive, or None when unreachable.

    The grid is padded with one ring of blocked cells so that neighbour indices never leave it
    (no bounds checks in the inner loop); flat indices and plain Python lists keep the loop
    cheap (numpy scalar access per node would dominate).
    """
    nx = int(blocked.shape[1])
    w = nx + 2
    free = np.pad(~blocked, 1, constant_values=False).ravel().tolist()
    s = (start[0] + 1) * w + start[1] + 1
    t = (goal[0] + 1) * w + goal[1] + 1
    if s == t:
        return [start]
    ty, tx = divmod(t, w)
    # (flat offset, cost, orthogonal neighbour offsets that must be free for a diagonal)
    moves = [
        (1, 1.0, ()), (-1, 1.0, ()), (w, 1.0, ()), (-w, 1.0, ()),
        (w + 1, _SQRT2, (w, 1)), (w - 1, _SQRT2, (w, -1)),
        (-w + 1, _SQRT2, (-w, 1)), (-w - 1, _SQRT2, (-w, -1)),
    ]
    k = _SQRT2 - 2.0

    def h(i: int) -> float:
        iy, ix = divmod(i, w)
        dx, dy = abs(ix - tx), abs(iy - ty)
        return dx + dy + k * min(dx, dy)

    g = {s: 0.0}
    parent = {s: -1}
    closed = bytearray(len(free))
    hs = h(s)
    heap = [(hs, hs, s)]  # ties broken towards the goal (smaller h) -> fewer expansions
    while heap:
        _, _, i = heapq.heappop(heap)
        if closed[i]:
            continue
        if i == t:
            break
        closed[i] = 1
        gi = g[i]
        for off, cost, ortho in moves:
            j = i + off
            if not free[j] or closed[j]:
                continue
            if ortho and not (free[i + ortho[0]] and free[i + ortho[1]]):
                continue  # no corner cutting between two blocked cells
            gj = gi + cost
            if gj < g.get(j, math.inf):
                g[j] = gj
                parent[j] = i
                hj = h(j)
                heapq.heappush(heap, (gj + hj, hj, j))
    else:
        return None
    return _unwind(parent, t, w)


def _unwind(parent: dict[int, int], t: int, w: int) -> list[tuple[int, int]]:
    """The cells (iy, ix) of the unpadded grid from the start to the flat padded index ``t``."""
    path = []
    i = t
    while i != -1:
        iy, ix = divmod(i, w)
        path.append((iy - 1, ix - 1))
        i = parent[i]
    return path[::-1]


# ---------------------------------------------------------------- shortening


def _turning_points(centres: FloatArray) -> FloatArray:
    """Keep the first and last centre and every centre where the step direction changes."""
    if len(centres) <= 2:
        return centres
    d = np.diff(centres, axis=0)
    turn = np.any(np.abs(d[1:] - d[:-1]) > 1e-9, axis=1)
    keep = np.concatenate([[True], turn, [True]])
    kept: FloatArray = centres[keep]
    return kept


def _shorten(pts: FloatArray, obstacles: tuple[Obstacle, ...], c: float) -> FloatArray:
    """Greedy farthest-visible thinning of the polyline ``pts`` (first and last kept).

    Consecutive points of ``pts`` are grid neighbours along free cells, so when no later
    point is visible the next one is kept as is (the grid step itself).
    """
    keep = [0]
    i, n = 0, len(pts)
    while i < n - 1:
        j = i + 1
        # farthest first, in chunks: stop at the first chunk with a visible point
        for hi in range(n, i + 1, -_LOS_CHUNK):
            lo = max(i + 1, hi - _LOS_CHUNK)
            vis = _visible(pts[i], pts[lo:hi], obstacles, c)
            if np.any(vis):
                j = lo + int(np.flatnonzero(vis)[-1])
                break
        keep.append(j)
        i = j
    return pts[keep]


def _visible(
    p: FloatArray, qs: FloatArray, obstacles: tuple[Obstacle, ...], c: float
) -> FloatArray:
    """For each q in ``qs`` (N, 2): is every point of segment p-q at distance >= c from all
    obstacles? Exact, assuming p and q are themselves clear (then a segment that crosses no
    edge cannot lie inside a convex shape). A tiny positive floor keeps c = 0 from accepting
    segments that graze through a shape's boundary.
    """
    qs = np.atleast_2d(qs)
    thresh = max(c, 1e-9)
    ok = np.ones(len(qs), dtype=bool)
    circles = [o for o in obstacles if isinstance(o, Circle)]
    if circles:
        cen = np.asarray([o.center for o in circles], dtype=np.float64)
        rad = np.asarray([o.radius for o in circles], dtype=np.float64)
        d = _point_segment_distance(cen[None, :, :], p[None, None, :], qs[:, None, :])
        ok &= np.all(d - rad[None, :] >= thresh, axis=1)
    edges_a, edges_b = _edges(obstacles)
    step = max(1, _PAIR_BLOCK // max(1, len(qs)))
    for k in range(0, len(edges_a), step):  # edge blocks: (N x E) temporaries stay small
        d = _segment_segment_distance(p, qs, edges_a[k:k + step], edges_b[k:k + step])
        ok &= np.all(d >= thresh, axis=1)
    return ok


def _edges(obstacles: tuple[Obstacle, ...]) -> tuple[FloatArray, FloatArray]:
    """Boundary edges (E, 2) start / end of every non-circle obstacle."""
    a: list[FloatArray] = []
    b: list[FloatArray] = []
    for o in obstacles:
        if isinstance(o, Segment):
            a.append(np.asarray([o.a], dtype=np.float64))
            b.append(np.asarray([o.b], dtype=np.float64))
        elif isinstance(o, Box | Polygon):
            v = box_vertices(o) if isinstance(o, Box) else np.asarray(o.vertices, np.float64)
            a.append(v)
            b.append(np.roll(v, -1, axis=0))
    if not a:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.vstack(a), np.vstack(b)


def _point_segment_distance(x: FloatArray, a: FloatArray, b: FloatArray) -> FloatArray:
    """|x - closest point of segment a-b|, broadcasting over leading axes (last axis = 2)."""
    ab = b - a
    den = np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
    t = np.clip(np.sum((x - a) * ab, axis=-1) / den, 0.0, 1.0)
    dist: FloatArray = np.linalg.norm(x - (a + t[..., None] * ab), axis=-1)
    return dist


def _segment_segment_distance(
    p: FloatArray, qs: FloatArray, ea: FloatArray, eb: FloatArray
) -> FloatArray:
    """Distance (N, E) between segments p-qs[n] and edges ea[e]-eb[e].

    Zero when they cross; otherwise the smallest of the four end-point-to-segment distances
    (the minimum of the distance between two non-crossing segments is attained at an end point).
    """
    P0 = np.broadcast_to(p, qs.shape)[:, None, :]
    P1 = qs[:, None, :]
    Q0, Q1 = ea[None, :, :], eb[None, :, :]

    def orient(a: FloatArray, b: FloatArray, x: FloatArray) -> FloatArray:
        return (b[..., 0] - a[..., 0]) * (x[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (
            x[..., 0] - a[..., 0]
        )

    cross = (orient(P0, P1, Q0) * orient(P0, P1, Q1) < 0) & (
        orient(Q0, Q1, P0) * orient(Q0, Q1, P1) < 0
    )
    d = np.minimum(
        np.minimum(_point_segment_distance(P0, Q0, Q1), _point_segment_distance(P1, Q0, Q1)),
        np.minimum(_point_segment_distance(Q0, P0, P1), _point_segment_distance(Q1, P0, P1)),
    )
    return np.where(cross, 0.0, d)
