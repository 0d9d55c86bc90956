"""The path figure (sim_client.experiments.plots): the contact mark's place, and a figure with
every layer drawn (no simulator: a made-up episode on a built-in map)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sim_client.experiments.plots import nearest_wall_point, plot_paths
from sim_client.nav.scenarios import load


def test_the_contact_mark_is_the_wall_point_nearest_the_footprint() -> None:
    """corridor_70's lower wall is the box x 1.8..2.8, y 0..1.15: a one-circle robot at
    (2.3, 1.3) (0.15 m above its top face) is nearest to (2.3, 1.15); near the corner, the
    corner itself."""
    sc = load("corridor_70")
    assert nearest_wall_point(sc, 2.3, 1.3, 0.4) == pytest.approx([2.3, 1.15], abs=1e-4)
    p = nearest_wall_point(sc, 1.7, 1.25, 0.0)
    assert p == pytest.approx([1.8, 1.15], abs=1e-4)
    # a long footprint: the circle nearest the wall decides (the hands, 0.236 m ahead of the
    # pelvis); facing the lower wall's left face from (1.2, 1.0): the face point (1.8, 1.0)
    g1 = sc.with_footprint("g1_measured")
    assert nearest_wall_point(g1, 1.2, 1.0, 0.0) == pytest.approx([1.8, 1.0], abs=1e-9)
    # facing away, the rear circle (0.04 m behind) is nearer to nothing: still the same face
    assert nearest_wall_point(g1, 1.2, 1.0, math.pi) == pytest.approx([1.8, 1.0], abs=1e-9)


def test_the_path_figure_draws_walls_footprints_and_contacts(tmp_path: Path) -> None:
    xs = np.linspace(0.6, 4.0, 60)
    trace = [[x, 1.5, 0.0, 1.0 if 30 <= k < 34 else 0.0] for k, x in enumerate(xs)]
    ep = {"model_key": "se2_koopman", "success": True, "goal": [4.0, 1.5],
          "trace": trace, "path": [r[:2] for r in trace]}
    out = tmp_path / "p.png"
    plot_paths("corridor_70", "g1_measured", [ep], out)
    assert out.stat().st_size > 5000
    import matplotlib.image as mpimg

    img = mpimg.imread(out)
    red = (img[..., 0] > 0.8) & (img[..., 1] < 0.3) & (img[..., 2] < 0.3)
    assert red.sum() > 5  # the contact crosses are drawn
