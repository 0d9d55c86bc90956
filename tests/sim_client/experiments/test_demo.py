"""``koopnav-sim demo`` on a tiny collected dataset with one map (marked ``sim``): it starts its
own service, and the outputs must exist and be consistent.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_client.experiments.demo import DemoConfig, run_demo


@pytest.mark.sim
def test_demo_smoke_tiny(assets_dir: Path, tmp_path: Path) -> None:
    """The demo starts its own service, collects, fits both models, runs one corridor."""
    out = tmp_path / "demo"
    r = run_demo(DemoConfig(out=out, trajectories=4, duration_s=12.0, workers=1,
                            maps=("corridor_70",), assets=str(assets_dir), progress=False))
    assert len(r["episodes"]) == 2 and {e["model_key"] for e in r["episodes"]} == \
        {"koopman_pa", "se2_koopman"}
    for png in ("eigenvalues.png", "prediction.png", "path_corridor_70.png"):
        assert (out / png).stat().st_size > 1000, png
    md = (out / "demo.md").read_text()
    assert "![eigenvalues](eigenvalues.png)" in md and "| corridor_70 | Koopman PA |" in md
    assert r["clipping"]["Koopman PA"]["spectral_radius_after"] <= 1.0 + 1e-6
