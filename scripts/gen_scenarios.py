"""Write the built-in scenario files ``sim_client/nav/scenarios/*.json`` and their pictures.

Run from the repository root: ``.venv/bin/python scripts/gen_scenarios.py`` (rewrites the JSON
and ``docs/img/scenario_*.png``). The JSON files are the source of truth that
``sim_client.nav.scenarios.load`` reads; this script only documents how they were laid out.
"""

from __future__ import annotations

import json
from pathlib import Path

from sim_client.nav import scenarios as S

ROOT = Path(__file__).resolve().parents[1]
WALL = 0.1  # maze wall thickness, m


def box(x0: float, y0: float, x1: float, y1: float) -> dict:
    """Axis-aligned box obstacle from its corners (the MPC API's centre/size form)."""
    return {"type": "box", "center": [round((x0 + x1) / 2, 4), round((y0 + y1) / 2, 4)],
            "size": [round(x1 - x0, 4), round(y1 - y0, 4)], "yaw": 0.0}


def corridor(name: str, gap: float, desc: str, offset: float = 0.0, limit: float = 10.0) -> dict:
    """Section VI-D's corridor: two walls 1 m long leaving ``gap``; start left, goal right.

    ``offset`` moves the gap's centre line up from the start region's (the offset entrance:
    the wall constraint is active while the robot lines up).
    """
    yc = 1.5 + offset
    return {
        "name": name, "description": desc,
        "bounds": [0.0, 0.0, 4.8, 3.0],
        "obstacles": [box(1.8, 0.0, 2.8, yc - gap / 2), box(1.8, yc + gap / 2, 2.8, 3.0)],
        "start": {"region": [0.4, 1.2, 0.9, 1.8], "yaw": [-0.3, 0.3]},
        "goal": {"region": [3.7, 1.2 + offset, 4.2, 1.8 + offset]},
        "time_limit_s": limit, "footprint": "paper_one_circle", "goal_tolerance": 0.2,
        "speed": 0.5, "horizon": 8, "wall_height": 1.2,
    }


def l_corridor() -> dict:
    """A 70 cm corridor going +x, then turning left (+y): one 90 degree turn between walls."""
    return {
        "name": "corridor_L", "description": "L-shaped 70 cm corridor (one left turn)",
        "bounds": [0.0, 0.5, 3.0, 4.2],
        "obstacles": [box(0.0, 0.5, 2.9, 0.8),      # floor of the horizontal leg
                      box(2.6, 0.8, 2.9, 4.2),      # outer wall of the vertical leg
                      box(0.0, 1.5, 1.9, 4.2)],     # inner block of the corner
        "start": {"region": [0.3, 1.05, 0.7, 1.25], "yaw": [-0.2, 0.2]},
        "goal": {"region": [2.1, 3.5, 2.4, 3.8]},
        "time_limit_s": 20.0, "footprint": "paper_one_circle", "goal_tolerance": 0.2,
        "speed": 0.5, "horizon": 8, "wall_height": 1.2,
    }


def maze(name: str, w: float) -> dict:
    """A serpentine maze of three lanes of width ``w`` (two U-turns, four 90 degree turns).

    After the "artifact maze" of Thirugnanam et al. 2022 in spirit, not a copy: lanes 3.4 m
    long, walls 0.1 m thick, each U-turn a ``w`` x ``w`` opening. Start and goal are drawn
    from point sets: starts in the bottom lane, goals in the top lane.
    """
    L = 3.4
    H = 3 * w + 2 * WALL
    t = WALL
    obs = [box(-t, -t, L + t, 0.0), box(-t, H, L + t, H + t),        # bottom, top
           box(-t, 0.0, 0.0, H), box(L, 0.0, L + t, H),              # left, right
           box(0.0, w, L - w, w + t),                                # lane 1 | lane 2, open right
           box(w, 2 * w + t, L, 2 * w + 2 * t)]                      # lane 2 | lane 3, open left
    c1, c3 = w / 2, 2 * w + 2 * t + w / 2
    return {
        "name": name, "description": f"serpentine maze, {round(w * 100)} cm passages",
        "bounds": [-t, -t, L + t, H + t],
        "obstacles": obs,
        "start": {"points": [[0.4, c1], [0.9, c1], [1.4, c1]], "yaw": [0.0, 0.0]},
        "goal": {"points": [[0.5, c3], [1.0, c3], [1.5, c3]]},
        "time_limit_s": 50.0, "footprint": "paper_two_circles", "goal_tolerance": 0.2,
        "speed": 0.4, "horizon": 8, "wall_height": 1.2,
    }


def main() -> None:
    specs = [
        corridor("corridor_70", 0.70, "Corridor 1 of the paper: 70 cm gap"),
        corridor("corridor_55", 0.55, "Corridor 2 of the paper: 55 cm gap"),
        corridor("corridor_46", 0.46, "harder than the paper: 46 cm gap"),
        corridor("corridor_offset", 0.55, "55 cm gap whose centre is 0.6 m off the start line",
                 offset=0.6, limit=12.0),
        l_corridor(),
        maze("maze_90", 0.90),
        maze("maze_80", 0.80),
    ]
    S.SCENARIO_DIR.mkdir(exist_ok=True)
    img = ROOT / "docs" / "img"
    img.mkdir(parents=True, exist_ok=True)
    for spec in specs:
        sc = S.validate(spec, spec["name"])
        (S.SCENARIO_DIR / f"{spec['name']}.json").write_text(json.dumps(spec, indent=1) + "\n")
        S.plot(sc, img / f"scenario_{spec['name']}.png")
        print("wrote", spec["name"])


if __name__ == "__main__":
    main()
