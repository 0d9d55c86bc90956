"""Figures more than one experiment draws: every episode's path over its map. matplotlib
(optional) is imported where a figure is drawn, with the Agg backend (no display needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sim_client.experiments.common import label
from sim_client.nav.scenarios import draw_obstacles, figure_size, load


def plot_paths(scenario: str, footprint: str, episodes: list[dict[str, Any]], path: Path
               ) -> None:
    """Every episode's pelvis path over the map, one colour per model (solid = success)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = load(scenario)
    x0, y0, x1, y1 = sc.bounds
    # same figure proportions as scenarios.plot
    fig, ax = plt.subplots(figsize=figure_size(sc.bounds), dpi=80)
    draw_obstacles(ax, sc.obstacles)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    keys = list(dict.fromkeys(e["model_key"] for e in episodes))
    for e in episodes:
        c = colours[keys.index(e["model_key"]) % len(colours)]
        xy = np.asarray(e["path"])
        if len(xy):
            ax.plot(xy[:, 0], xy[:, 1], color=c, lw=1.0, ls="-" if e["success"] else ":")
            ax.plot(*xy[0], marker="o", color=c, ms=3)
            ax.plot(*e["goal"], marker="*", color=c, ms=6)
    for k in keys:
        ax.plot([], [], color=colours[keys.index(k) % len(colours)], label=label(k))
    ax.set_xlim(x0 - 0.1, x1 + 0.1)
    ax.set_ylim(y0 - 0.1, y1 + 0.1)
    ax.set_aspect("equal")
    ax.set_title(f"{scenario}, footprint {footprint} (dotted: failed)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
