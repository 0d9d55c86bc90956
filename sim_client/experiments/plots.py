"""Figures more than one experiment draws: every episode's path over its map. matplotlib
(optional) is imported where a figure is drawn, with the Agg backend (no display needed).

A path figure shows, in metres on both axes: the walls (dark grey), each episode's pelvis path
(one colour per model; solid = success, dotted = failure), its start (dot) and goal (star), the
robot's footprint (the circles the MPC and the violation metric use) outlined at
:data:`FOOTPRINT_POSES` poses evenly spaced along the path, and the ticks with a MuJoCo
robot-wall contact as red crosses at the wall point nearest to the footprint then (the
contact's place on the wall, to the accuracy of the footprint). A figure of one episode has its
verdict (:mod:`sim_client.nav.verdict`) in the title.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sim_client.experiments.common import label
from sim_client.nav.scenarios import (
    Scenario,
    box_vertices,
    draw_obstacles,
    figure_size,
    footprint_centres,
    load,
    signed_distance,
)

#: footprint outlines drawn per episode path (start and end included)
FOOTPRINT_POSES = 5
#: contact marks drawn per episode at most (evenly thinned: long scrapes are many ticks)
MAX_CONTACT_MARKS = 40


def _nearest_on(p: np.ndarray, ob: dict[str, Any]) -> np.ndarray:
    """The point of obstacle ``ob``'s boundary nearest to ``p`` (exact: circle, box, polygon
    edges, segment)."""
    if ob["type"] == "circle":
        c = np.asarray(ob["center"], float)
        d = p - c
        n = float(np.linalg.norm(d))
        return c + (d / n if n > 1e-12 else np.array([1.0, 0.0])) * float(ob["radius"])
    if ob["type"] == "segment":
        a, b = np.asarray(ob["a"], float), np.asarray(ob["b"], float)
        edges = [(a, b)]
    else:
        v = (box_vertices(ob["center"], ob["size"], float(ob.get("yaw", 0.0)))
             if ob["type"] == "box" else np.asarray(ob["vertices"], float))
        edges = list(zip(v, np.roll(v, -1, axis=0), strict=True))
    best, best_d = p, np.inf
    for a, b in edges:
        ab = b - a
        t = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-18), 0.0, 1.0))
        q = a + t * ab
        if (d := float(np.linalg.norm(p - q))) < best_d:
            best, best_d = q, d
    return best


def nearest_wall_point(sc: Scenario, x: float, y: float, yaw: float) -> np.ndarray:
    """The point of the walls nearest to the robot's footprint at pose (x, y, yaw): over the
    footprint circles and obstacles, the boundary point with the smallest signed distance
    minus the circle's radius (where the footprint touches, or comes closest)."""
    c = footprint_centres(sc.footprint, x, y, yaw)
    radii = np.array([f["radius"] for f in sc.footprint], float)
    best, best_gap = c[0], np.inf
    for ob in sc.obstacles:
        gap = signed_distance(c, ob) - radii
        i = int(np.argmin(gap))
        if gap[i] < best_gap:
            best, best_gap = _nearest_on(c[i], ob), float(gap[i])
    return np.asarray(best, float)


def _scenario(scenario: str, footprint: str) -> Scenario:
    sc = load(scenario)
    return sc if footprint == "paper" else sc.with_footprint(footprint)


def plot_paths(scenario: str, footprint: str, episodes: list[dict[str, Any]], path: Path
               ) -> None:
    """Every episode's path over the map (see the module docstring); ``footprint`` is the
    benchmark's footprint argument ("paper": the scenario's own, else a built-in name).
    Episodes carry ``path`` (x, y rows) and optionally ``trace`` (x, y, yaw, contacts rows)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    sc = _scenario(scenario, footprint)
    x0, y0, x1, y1 = sc.bounds
    # same figure proportions as scenarios.plot
    w, h = figure_size(sc.bounds)
    # 160 dpi: a 3 m map is ~550 px wide; the legend sits right of the axes (not on a wall)
    fig, ax = plt.subplots(figsize=(w + 1.8, h + 0.4), dpi=160)
    draw_obstacles(ax, sc.obstacles)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    keys = list(dict.fromkeys(e["model_key"] for e in episodes))
    marked = False
    for e in episodes:
        c = colours[keys.index(e["model_key"]) % len(colours)]
        xy = np.asarray(e["path"], float).reshape(-1, 2)
        trace = np.asarray(e.get("trace") or [], float).reshape(-1, 4)
        if len(xy):
            ax.plot(xy[:, 0], xy[:, 1], color=c, lw=1.0, ls="-" if e["success"] else ":")
            ax.plot(*xy[0], marker="o", color=c, ms=3)
        ax.plot(*e["goal"], marker="*", color=c, ms=6)
        if len(trace):
            for k in np.linspace(0, len(trace) - 1, FOOTPRINT_POSES).round().astype(int):
                px, py, yaw = trace[k, :3]
                for (cx, cy), f in zip(footprint_centres(sc.footprint, px, py, yaw),
                                       sc.footprint, strict=True):
                    ax.add_patch(Circle((cx, cy), f["radius"], fill=False, ec=c, lw=0.5,
                                        alpha=0.7))
            hits = np.flatnonzero(trace[:, 3] > 0)
            if len(hits) > MAX_CONTACT_MARKS:
                hits = hits[np.linspace(0, len(hits) - 1, MAX_CONTACT_MARKS).round().astype(int)]
            if len(hits) and sc.obstacles:
                pts = np.array([nearest_wall_point(sc, *trace[k, :3]) for k in hits])
                ax.plot(pts[:, 0], pts[:, 1], "x", color="red", ms=4, mew=1.0,
                        label=None if marked else "wall contact")
                marked = True
    for k in keys:
        ax.plot([], [], color=colours[keys.index(k) % len(colours)], label=label(k))
    ax.set_xlim(x0 - 0.1, x1 + 0.1)
    ax.set_ylim(y0 - 0.1, y1 + 0.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)", fontsize=7)
    ax.set_ylabel("y (m)", fontsize=7)
    # one episode (a generated map's figure): its verdict in the title
    said = f": {episodes[0]['verdict']}" if len(episodes) == 1 and episodes[0].get("verdict") \
        else " (dotted: failed)"
    ax.set_title(f"{sc.name}, footprint {sc.footprint_name}{said}", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
