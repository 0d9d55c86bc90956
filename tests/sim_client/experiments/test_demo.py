"""``koopnav-sim demo`` on a tiny collected dataset with one map (marked ``sim``): it starts its
own service, and the outputs must exist and be consistent.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from sim_client.experiments.demo import DemoConfig, run_demo


@pytest.mark.sim
def test_demo_smoke_tiny(assets_dir: Path, tmp_path: Path) -> None:
    """The demo starts its own service, collects, fits both models, runs one corridor."""
    out = tmp_path / "demo"
    r = run_demo(DemoConfig(out=out, trajectories=4, duration_s=12.0, workers=1,
                            maps=("corridor_70",), assets=str(assets_dir), progress=False))
    assert len(r["episodes"]) == 2 and {e["model_key"] for e in r["episodes"]} == \
        {"koopman_pa_w2", "se2_koopman"}
    for png in ("eigenvalues.png", "prediction.png", "path_corridor_70.png"):
        assert (out / png).stat().st_size > 1000, png
    md = (out / "demo.md").read_text()
    assert "![eigenvalues](eigenvalues.png)" in md and "| corridor_70 | Koopman PA (w=2) |" in md
    assert r["clipping"]["Koopman PA (w=2)"]["spectral_radius_after"] <= 1.0 + 1e-6
    assert "episodes collision-free" in md and r["footprint"] == "g1_measured"


def test_clipping_is_said_in_words_that_show_what_moved() -> None:
    from sim_client.experiments.demo import clipping_text

    text = clipping_text({"clipped": 4, "spectral_radius_before": 1.00021,
                          "spectral_radius_after": 1.0, "frobenius_change": 0.0123})
    assert text.startswith("4 eigenvalues outside the unit circle")
    assert "1 + 0.00021" in text and "0.0123" in text  # not "1.000 -> 1.000"
    assert "nothing clipped" in clipping_text({"clipped": 0, "spectral_radius_before": 0.98,
                                               "spectral_radius_after": 0.98})


def test_the_eigenvalue_figure_has_one_panel_per_model(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from matplotlib import image

    from sim_client.experiments.demo import plot_eigenvalues

    eig = {"before": [[1.0002, 0.0], [0.5, 0.2]], "after": [[1.0, 0.0], [0.5, 0.2]]}
    models: dict[str, dict[str, Any]] = {"A": {"id": "a", "eigenvalues": eig},
                                         "B": {"id": "b", "eigenvalues": eig},
                                         "MLP": {"id": "c"}}
    plot_eigenvalues(models, tmp_path / "e.png")
    one = tmp_path / "one.png"
    plot_eigenvalues({"A": models["A"]}, one)
    w2, w1 = image.imread(tmp_path / "e.png").shape[1], image.imread(one).shape[1]
    assert w2 == pytest.approx(2 * w1, rel=0.02)
