"""Navigation scenarios: maps, start/goal sets, limits and footprints (paper section VI-D).

A scenario is one JSON file (``sim_client/scenarios/<name>.json`` for the built-ins)::

    {"name": "corridor_70", "description": "...",
     "bounds": [xmin, ymin, xmax, ymax],
     "obstacles": [{"type": "box", "center": [x, y], "size": [w, h], "yaw": 0}, ...],
     "start": {"region": [x0, y0, x1, y1], "yaw": [lo, hi]}      # or {"points": [[x, y], ...]}
     "goal": {"region": [x0, y0, x1, y1]},                       # or {"points": [...]}
     "time_limit_s": 10, "footprint": "paper_one_circle", "goal_tolerance": 0.2,
     "speed": 0.5, "horizon": 8, "wall_height": 1.2}

Obstacles use exactly the shapes of the service's MPC API (``docs/planning.md``): circle, box,
convex polygon, segment. ``footprint`` is a built-in name (:data:`FOOTPRINTS`) or a list of
``{"offset": [dx, dy], "radius": r}`` circles in the body frame, as the API takes them.

The paper's footprints (section VI-D, "a 40cm circle for Corridor tasks, and two 30cm circles
for the Mazes"): we read 40 cm and 30 cm as **diameters**, i.e. radii 0.20 m and 0.15 m. The
other reading (radius 0.4 m, an 80 cm disc) cannot pass the paper's own 55 cm or 70 cm gaps, and
0.2 m is also the service's default footprint. The maze's two circles sit 0.1 m ahead of and
behind the pelvis along the heading (the paper gives no offsets).

Validation (:func:`validate`) collects every problem of a file and raises **one**
:class:`ScenarioError` listing them: unknown obstacle type or malformed shape, regions/points
outside the bounds, start or goal positions whose footprint (its circumscribed circle) would
overlap an obstacle, a non-positive time limit or tolerance, an unknown footprint name.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim_client.errors import ConfigError
from sim_client.g1 import constants as C

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"

#: Named footprints; ``g1_measured`` comes from :mod:`sim_client.g1.constants` (measured on the
#: MuJoCo model, see ``sim_client.g1.world.measure_footprint``).
PAPER_ONE_CIRCLE: tuple[dict[str, Any], ...] = ({"offset": [0.0, 0.0], "radius": 0.2},)
PAPER_TWO_CIRCLES: tuple[dict[str, Any], ...] = (
    {"offset": [0.1, 0.0], "radius": 0.15},
    {"offset": [-0.1, 0.0], "radius": 0.15},
)


def _circles(table: tuple[tuple[float, float, float], ...]) -> tuple[dict[str, Any], ...]:
    return tuple({"offset": [dx, dy], "radius": r} for dx, dy, r in table)


FOOTPRINTS: dict[str, Any] = {
    "paper_one_circle": lambda: PAPER_ONE_CIRCLE,
    "paper_two_circles": lambda: PAPER_TWO_CIRCLES,
    "g1_measured": lambda: _circles(C.G1_MEASURED_FOOTPRINT),
    "g1_measured_k3": lambda: _circles(C.G1_MEASURED_FOOTPRINT_K3),
    "g1_all_gaits": lambda: _circles(C.G1_ALL_GAITS_FOOTPRINT),
}

SHAPES = ("circle", "box", "polygon", "segment")


class ScenarioError(ConfigError):
    """A scenario file is invalid or unknown; the message lists every problem."""


# --- geometry (signed distances, the service's conventions: negative inside) ------------------


def box_vertices(center: Any, size: Any, yaw: float = 0.0) -> np.ndarray:
    """The 4 corners (counter-clockwise) of a box obstacle of full ``size`` rotated by ``yaw``."""
    cx, cy = map(float, center)
    hw, hh = float(size[0]) / 2.0, float(size[1]) / 2.0
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh]])
    return local @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points ``p`` (N, 2) to the segment a-b."""
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-18), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def _poly_sd(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Signed distance of points to a convex polygon (either orientation)."""
    n = len(v)
    d = np.min([_seg_dist(p, v[i], v[(i + 1) % n]) for i in range(n)], axis=0)
    e = np.roll(v, -1, axis=0) - v
    cross = e[:, 0][None, :] * (p[:, 1:2] - v[:, 1][None, :]) - e[:, 1][None, :] * (
        p[:, 0:1] - v[:, 0][None, :]
    )
    inside = np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)
    return np.where(inside, -d, d)


def signed_distance(points: Any, obstacle: dict[str, Any]) -> np.ndarray:
    """Signed distance (m) from points (N, 2) to one obstacle in the MPC API's JSON shape."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    t = obstacle["type"]
    if t == "circle":
        return np.linalg.norm(p - np.asarray(obstacle["center"], float), axis=1) - float(
            obstacle["radius"]
        )
    if t == "box":
        v = box_vertices(obstacle["center"], obstacle["size"], float(obstacle.get("yaw", 0.0)))
        return _poly_sd(p, v)
    if t == "polygon":
        return _poly_sd(p, np.asarray(obstacle["vertices"], float))
    if t == "segment":
        return _seg_dist(p, np.asarray(obstacle["a"], float), np.asarray(obstacle["b"], float))
    raise ScenarioError(f"unknown obstacle type {t!r} (one of {', '.join(SHAPES)})")


def min_signed_distance(points: Any, obstacles: list[dict[str, Any]]) -> np.ndarray:
    """Per point, the smallest signed distance to any obstacle (+inf with none)."""
    p = np.atleast_2d(np.asarray(points, dtype=float))
    out = np.full(len(p), np.inf)
    for ob in obstacles:
        out = np.minimum(out, signed_distance(p, ob))
    return out


def footprint_centres(footprint: list[dict[str, Any]], x: float, y: float, yaw: float
                      ) -> np.ndarray:
    """World positions (K, 2) of the footprint circles of a robot at pose (x, y, yaw)."""
    off = np.array([c["offset"] for c in footprint], dtype=float)
    c, s = math.cos(yaw), math.sin(yaw)
    return off @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def clearance(footprint: list[dict[str, Any]], obstacles: list[dict[str, Any]],
              x: float, y: float, yaw: float) -> float:
    """``min_i (sd(c_i) - r_i)``: how far the footprint at pose (x, y, yaw) is from the
    nearest obstacle (negative: the depth it is in); +inf without obstacles."""
    if not obstacles:
        return math.inf
    centres = footprint_centres(footprint, x, y, yaw)
    radii = np.array([c["radius"] for c in footprint], dtype=float)
    return float(np.min(min_signed_distance(centres, obstacles) - radii))


def violation_depth(footprint: list[dict[str, Any]], obstacles: list[dict[str, Any]],
                    x: float, y: float, yaw: float) -> float:
    """Deepest penetration (m) of any footprint circle into any obstacle; 0 when clear.

    Section VI-D's "violation depth": ``max_i max(0, r_i - sd(c_i))``.
    """
    if not obstacles:
        return 0.0
    centres = footprint_centres(footprint, x, y, yaw)
    radii = np.array([c["radius"] for c in footprint], dtype=float)
    sd = min_signed_distance(centres, obstacles)
    return float(max(0.0, float(np.max(radii - sd))))


def half_width(footprint: list[dict[str, Any]]) -> float:
    """``max(|offset_y| + radius)``: half the width of the footprint across its heading.

    The A* clearance of a session (docs/navigation.md): the robot walks along the path's
    heading, so its width, not its circumscribed disc, decides what it fits through.
    """
    return max(abs(float(c["offset"][1])) + float(c["radius"]) for c in footprint)


def circumscribed_radius(footprint: list[dict[str, Any]]) -> float:
    """``max(|offset| + radius)``: the disc about the pelvis that holds the whole footprint."""
    return max(math.hypot(*c["offset"]) + float(c["radius"]) for c in footprint)


# --- the scenario -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Scenario:
    """One validated scenario (see the module docstring for the file format)."""

    name: str
    bounds: tuple[float, float, float, float]
    obstacles: list[dict[str, Any]]
    start: dict[str, Any]
    goal: dict[str, Any]
    time_limit_s: float
    footprint: list[dict[str, Any]]
    footprint_name: str
    goal_tolerance: float = 0.2
    speed: float = 0.5
    horizon: int = 8
    wall_height: float = 1.2
    description: str = ""
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    def with_footprint(self, name_or_circles: str | list[dict[str, Any]]) -> Scenario:
        """The same map with another footprint (``--footprint g1_measured``)."""
        fp, name = resolve_footprint(name_or_circles)
        return Scenario(**{**self.__dict__, "footprint": fp, "footprint_name": name})

    def sample(self, seed: int, clearance: float | None = None
               ) -> tuple[tuple[float, float, float], tuple[float, float]]:
        """Start pose (x, y, yaw) and goal (x, y) drawn with ``seed`` (reproducible).

        Regions are sampled uniformly; point sets uniformly among the points, the goal never
        equal to the start point. The start heading is drawn from ``start.yaw`` (default 0).
        A start or goal closer than ``clearance`` (default: this footprint's :func:`half_width`,
        the A* clearance of a session) to an obstacle is drawn again, so the planner never
        rejects a drawn pair; a benchmark passes the widest footprint it compares so that every
        footprint meets the same pairs. :class:`ScenarioError` if 1000 draws find none.
        """
        need = half_width(self.footprint) if clearance is None else float(clearance)
        rng = np.random.default_rng(np.random.SeedSequence(seed))

        def clear(p: tuple[float, float]) -> bool:
            return not self.obstacles or float(
                min_signed_distance(np.array([p]), self.obstacles)[0]) >= need

        # Bounded: 1000 draws; the validation keeps every set away from the walls by the
        # scenario footprint's circumscribed radius, so this only loops for a wider footprint.
        for _ in range(1000):
            sx, sy = _draw(self.start, rng)
            if clear((sx, sy)):
                break
        else:
            raise ScenarioError(f"{self.name}: no start {need:.3f} m from every wall")
        lo, hi = self.start.get("yaw", [0.0, 0.0])
        yaw = float(rng.uniform(lo, hi)) if hi > lo else float(lo)
        for _ in range(1000):
            gx, gy = _draw(self.goal, rng)
            if math.hypot(gx - sx, gy - sy) > 2 * self.goal_tolerance and clear((gx, gy)):
                break
        else:
            raise ScenarioError(f"{self.name}: no goal {need:.3f} m from every wall and "
                                f"{2 * self.goal_tolerance:.2f} m from the start")
        return (sx, sy, yaw), (gx, gy)


def _draw(spec: dict[str, Any], rng: np.random.Generator) -> tuple[float, float]:
    if "points" in spec:
        p = spec["points"][int(rng.integers(len(spec["points"])))]
        return float(p[0]), float(p[1])
    x0, y0, x1, y1 = spec["region"]
    return float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1))


def resolve_footprint(value: Any) -> tuple[list[dict[str, Any]], str]:
    """A footprint name or circle list -> (circles, name); :class:`ScenarioError` if bad."""
    if isinstance(value, str):
        if value not in FOOTPRINTS:
            raise ScenarioError(
                f"unknown footprint {value!r} (built-in: {', '.join(sorted(FOOTPRINTS))})"
            )
        return [dict(c) for c in FOOTPRINTS[value]()], value
    problems: list[str] = []
    _check_footprint(value, problems)
    if problems:
        raise ScenarioError("; ".join(problems))
    return [{"offset": list(map(float, c["offset"])), "radius": float(c["radius"])}
            for c in value], "custom"


def _num_list(v: Any, n: int) -> bool:
    return (isinstance(v, list) and len(v) == n
            and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v))


def _check_footprint(fp: Any, problems: list[str]) -> None:
    if not isinstance(fp, list) or not fp:
        problems.append("footprint: expected a name or a non-empty list of circles")
        return
    for i, c in enumerate(fp):
        if not (isinstance(c, dict) and _num_list(c.get("offset"), 2)
                and isinstance(c.get("radius"), (int, float)) and c["radius"] > 0):
            problems.append(f"footprint[{i}]: expected {{'offset': [dx, dy], 'radius': r > 0}}")


def _check_obstacle(i: int, ob: Any, problems: list[str]) -> bool:
    where = f"obstacles[{i}]"
    if not isinstance(ob, dict) or ob.get("type") not in SHAPES:
        t = ob.get("type") if isinstance(ob, dict) else type(ob).__name__
        problems.append(f"{where}: unknown shape {t!r} (one of {', '.join(SHAPES)})")
        return False
    t = ob["type"]
    ok = True
    if t == "circle":
        ok = _num_list(ob.get("center"), 2) and isinstance(ob.get("radius"), (int, float)) \
            and ob["radius"] > 0
    elif t == "box":
        ok = (_num_list(ob.get("center"), 2) and _num_list(ob.get("size"), 2)
              and min(ob["size"]) > 0 and isinstance(ob.get("yaw", 0.0), (int, float)))
    elif t == "polygon":
        v = ob.get("vertices")
        ok = isinstance(v, list) and len(v) >= 3 and all(_num_list(p, 2) for p in v)
        if ok and not _convex(np.asarray(v, float)):
            problems.append(f"{where}: polygon must be convex")
            return False
    elif t == "segment":
        ok = _num_list(ob.get("a"), 2) and _num_list(ob.get("b"), 2) and ob["a"] != ob["b"]
    if not ok:
        problems.append(f"{where}: malformed {t} (see docs/planning.md for the shape)")
    return ok


def _convex(v: np.ndarray) -> bool:
    e = np.roll(v, -1, axis=0) - v
    f = np.roll(e, -1, axis=0)
    cross = e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]
    return bool(np.all(cross >= -1e-12) or np.all(cross <= 1e-12))


def _positions(spec: dict[str, Any], n: int = 9) -> np.ndarray:
    """Points standing for a start/goal set: the points, or an n x n grid over the region."""
    if "points" in spec:
        return np.asarray(spec["points"], float)
    x0, y0, x1, y1 = spec["region"]
    gx, gy = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def _check_set(key: str, spec: Any, problems: list[str]) -> bool:
    if not isinstance(spec, dict) or ("region" in spec) == ("points" in spec):
        problems.append(f"{key}: expected {{'region': [x0, y0, x1, y1]}} or {{'points': [...]}}")
        return False
    if "region" in spec:
        r = spec["region"]
        if not (_num_list(r, 4) and r[0] <= r[2] and r[1] <= r[3]):
            problems.append(f"{key}.region: expected [x0, y0, x1, y1] with x0 <= x1, y0 <= y1")
            return False
    else:
        pts = spec["points"]
        if not (isinstance(pts, list) and len(pts) >= 2 and all(_num_list(p, 2) for p in pts)):
            problems.append(f"{key}.points: expected at least 2 [x, y] points")
            return False
    if key == "start" and "yaw" in spec and not (_num_list(spec["yaw"], 2)
                                                 and spec["yaw"][0] <= spec["yaw"][1]):
        problems.append("start.yaw: expected [lo, hi] (rad)")
        return False
    return True


def _check_numbers(data: dict[str, Any], problems: list[str]) -> None:
    """Positive limits and tolerances, an integer horizon in 1..50, a time limit at all."""
    for key in ("time_limit_s", "goal_tolerance", "speed", "wall_height"):
        v = data.get(key, 1.0)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            problems.append(f"{key}: expected a positive number, got {v!r}")
    h = data.get("horizon", 8)
    if not (isinstance(h, int) and 1 <= h <= 50):
        problems.append(f"horizon: expected an integer in 1..50, got {h!r}")
    if "time_limit_s" not in data:
        problems.append("time_limit_s: required")


def _check_placement(key: str, pts: np.ndarray, b: list[float], obstacles: list[Any],
                     obs_ok: list[bool], rad: float, problems: list[str]) -> None:
    """The start or goal positions ``pts`` inside the bounds ``b`` and the footprint (radius
    ``rad``) clear of every valid obstacle."""
    out = (pts[:, 0] < b[0]) | (pts[:, 0] > b[2]) | (pts[:, 1] < b[1]) | (pts[:, 1] > b[3])
    if out.any():
        x, y = pts[int(np.argmax(out))]
        problems.append(f"{key}: ({x:.2f}, {y:.2f}) is outside the bounds {b}")
        return
    for i, ob in enumerate(obstacles):
        if not obs_ok[i]:
            continue
        sd = signed_distance(pts, ob)
        if (sd < rad).any():
            x, y = pts[int(np.argmin(sd))]
            problems.append(
                f"{key} overlaps obstacles[{i}]: the footprint (radius {rad:.2f} m) at "
                f"({x:.2f}, {y:.2f}) is {float(sd.min()):.3f} m from it"
            )


def validate(data: dict[str, Any], source: str = "<scenario>") -> Scenario:
    """Check a scenario dict; return the :class:`Scenario` or raise one :class:`ScenarioError`."""
    problems: list[str] = []
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a scenario must be a JSON object")
    name = str(data.get("name") or Path(source).stem)
    b: Any = data.get("bounds")
    bounds_ok = _num_list(b, 4) and b[0] < b[2] and b[1] < b[3]
    if not bounds_ok:
        problems.append("bounds: expected [xmin, ymin, xmax, ymax] with xmin < xmax, ymin < ymax")
    obstacles = data.get("obstacles", [])
    if not isinstance(obstacles, list):
        problems.append("obstacles: expected a list")
        obstacles = []
    obs_ok = [_check_obstacle(i, ob, problems) for i, ob in enumerate(obstacles)]
    fp_value = data.get("footprint", "paper_one_circle")
    footprint: list[dict[str, Any]] = []
    fp_name = "custom"
    try:
        footprint, fp_name = resolve_footprint(fp_value)
    except ScenarioError as exc:
        problems.append(str(exc))
    _check_numbers(data, problems)
    h = data.get("horizon", 8)
    good_obs = [ob for ob, ok in zip(obstacles, obs_ok, strict=True) if ok]
    rad = circumscribed_radius(footprint) if footprint else 0.0
    for key in ("start", "goal"):
        spec: Any = data.get(key)
        if not _check_set(key, spec, problems) or not bounds_ok:
            continue
        _check_placement(key, _positions(spec), b, obstacles, obs_ok, rad, problems)
    if problems:
        raise ScenarioError(f"scenario {source} is invalid: " + "; ".join(problems))
    return Scenario(
        name=name,
        bounds=tuple(map(float, b)),  # type: ignore[arg-type]
        obstacles=good_obs,
        start=data["start"],
        goal=data["goal"],
        time_limit_s=float(data["time_limit_s"]),
        footprint=footprint,
        footprint_name=fp_name,
        goal_tolerance=float(data.get("goal_tolerance", 0.2)),
        speed=float(data.get("speed", 0.5)),
        horizon=int(h),
        wall_height=float(data.get("wall_height", 1.2)),
        description=str(data.get("description", "")),
        raw=data,
    )


def names() -> list[str]:
    """The built-in scenario names (the files in ``sim_client/scenarios/``)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.json"))


def load(name_or_path: str | os.PathLike[str]) -> Scenario:
    """A built-in scenario by name, or a scenario file by path; errors list the valid names."""
    text = str(name_or_path)
    path = Path(text)
    if not (path.suffix == ".json" or os.sep in text) and (SCENARIO_DIR / f"{text}.json").is_file():
        path = SCENARIO_DIR / f"{text}.json"
    if not path.is_file():
        raise ScenarioError(
            f"unknown scenario {text!r}: not a file, and the built-in ones are "
            + ", ".join(names())
        )
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ScenarioError(f"scenario {path}: cannot read JSON: {exc}") from exc
    return validate(data, str(path))


def draw_obstacles(ax: Any, obstacles: list[dict[str, Any]]) -> None:
    """Fill every obstacle in dark grey on a matplotlib ``ax`` (segments as 2 pt lines)."""
    from matplotlib.patches import Circle, Polygon

    for ob in obstacles:
        t = ob["type"]
        if t == "circle":
            ax.add_patch(Circle(ob["center"], ob["radius"], color="0.3"))
        elif t in ("box", "polygon"):
            v = (box_vertices(ob["center"], ob["size"], ob.get("yaw", 0.0)) if t == "box"
                 else np.asarray(ob["vertices"]))
            ax.add_patch(Polygon(v, closed=True, color="0.3"))
        else:
            ax.plot([ob["a"][0], ob["b"][0]], [ob["a"][1], ob["b"][1]], color="0.3", lw=2)


def figure_size(bounds: tuple[float, float, float, float]) -> tuple[float, float]:
    """Inches of a map figure: 4 in along the longer side of ``bounds``, plus the margins."""
    x0, y0, x1, y1 = bounds
    big = max(y1 - y0, x1 - x0)
    return (4.0 * (x1 - x0) / big + 0.8, 4.0 * (y1 - y0) / big + 0.6)


def plot(scenario: Scenario, path: str | os.PathLike[str], trajectories: list[Any] | None = None
         ) -> None:
    """Draw the layout (obstacles, start and goal sets, optional trajectories) into a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    x0, y0, x1, y1 = scenario.bounds
    w, h = figure_size(scenario.bounds)
    # legend right of the axes, off the walls
    fig, ax = plt.subplots(figsize=(w + 1.0, h), dpi=160)
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="--", ec="0.6"))
    draw_obstacles(ax, scenario.obstacles)
    for key, colour in (("start", "tab:green"), ("goal", "tab:purple")):
        spec = scenario.start if key == "start" else scenario.goal
        if "region" in spec:
            rx0, ry0, rx1, ry1 = spec["region"]
            ax.add_patch(Rectangle((rx0, ry0), rx1 - rx0, ry1 - ry0, color=colour, alpha=0.35,
                                   label=key))
        else:
            p = np.asarray(spec["points"])
            ax.scatter(p[:, 0], p[:, 1], color=colour if key == "goal" else "tab:orange",
                       s=25, label=key, zorder=3)
    for traj in trajectories or []:
        traj = np.asarray(traj)
        ax.plot(traj[:, 0], traj[:, 1], lw=1.0)
    ax.set_xlim(x0 - 0.1, x1 + 0.1)
    ax.set_ylim(y0 - 0.1, y1 + 0.1)
    ax.set_aspect("equal")
    ax.set_title(scenario.name, fontsize=9)
    ax.set_xlabel("x (m)", fontsize=7)
    ax.set_ylabel("y (m)", fontsize=7)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
