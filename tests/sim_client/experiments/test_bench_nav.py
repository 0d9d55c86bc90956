"""``koopnav-sim bench-nav`` (Table II, paper section VI-D).

The aggregation is tested on made-up episodes (no simulator). The smoke test (marked ``sim``)
starts ``python -m service`` on 127.0.0.1 through
:func:`sim_client.experiments.demo.local_service` and runs the smallest settings: one corridor
pair with the data-free Integrator fitted from a synthetic log. It checks the outputs exist and
are consistent, not the models' quality (that is docs/navigation.md's measured tables).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from sim_client.cli import main
from sim_client.experiments.bench_nav import aggregate, markdown, tables
from sim_client.experiments.common import MODELS, fit_body
from sim_client.experiments.demo import local_service
from sim_client.g1 import constants as C
from tests.helpers import integrator_logs


def _ep(model: str, scenario: str, success: bool, contacts: int = 0, viol: float = 0.0,
        fp: str = "paper", margin: float = 0.0) -> dict[str, Any]:
    return {"model_key": model, "scenario": scenario, "success": success,
            "collision_free_success": success and contacts == 0, "contacts": contacts,
            "mean_violation": viol / 10, "max_violation": viol, "fell": False,
            "outcome": "goal_reached" if success else "stuck", "solve_ms_p50": 3.0,
            "footprint_arg": fp, "margin": margin}


def test_table2_aggregates_per_map_paper_harder_and_total() -> None:
    eps = [_ep("integrator", "corridor_70", True), _ep("integrator", "corridor_70", False),
           _ep("integrator", "corridor_46", True, contacts=3, viol=0.02),
           _ep("se2_koopman", "corridor_70", True), _ep("se2_koopman", "corridor_46", True),
           _ep("integrator", "corridor_70", True, fp="g1_measured", margin=0.03)]
    t = tables(eps)
    assert [(x["footprint"], x["margin"]) for x in t] == [("paper", 0.0), ("g1_measured", 0.03)]
    rows = {r["model"]: r for r in t[0]["rows"]}
    integ = rows["integrator"]
    assert integ["maps"]["corridor_70"]["success"] == 0.5
    assert integ["paper_maps"]["n"] == 2 and integ["harder_maps"]["n"] == 1
    assert integ["total"]["success"] == pytest.approx(2 / 3)
    assert integ["total"]["collision_free"] == pytest.approx(1 / 3)
    assert integ["total"]["contact_ticks"] == 3 and integ["total"]["max_violation"] == 0.02
    assert integ["total"]["outcomes"] == {"goal_reached": 2, "stuck": 1}
    assert rows["se2_koopman"]["total"]["success"] == 1.0
    assert aggregate([]) == {"n": 0}
    md = markdown({"command": "koopnav-sim bench-nav ...", "pairs": {"corridor_70": 2},
                   "model_ids": {"integrator": "mdl_x"}, "tables": t, "wall_s": 1.0})
    assert "| Integrator | 50% (50%)" in md and "margin 0.03 m" in md


@pytest.mark.sim
def test_bench_nav_smoke_one_pair_integrator(assets_dir: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    logs = integrator_logs(tmp_path / "logs")
    out = tmp_path / "bench"
    argv = ["bench-nav", "--out", str(out), "--models", "integrator", "--maps", "corridor_70",
            "--pairs-corridor", "1", "--footprints", "paper", "--logs", str(logs),
            "--assets", str(assets_dir), "--no-progress"]
    with local_service(tmp_path / "store") as url:
        rc = main([*argv, "--server", url])
        first = capsys.readouterr()
        assert rc == 0, first.err
        summary = out / "episodes" / f"paper_m{C.DEFAULT_MARGIN:g}" / "corridor_70" / \
            "seed0_integrator" / "summary.json"
        stamp = summary.stat().st_mtime_ns
        # Run again: the model (models.json) and the finished episode are reused, not redone.
        assert main([*argv, "--server", url]) == 0
        again = capsys.readouterr()
    assert rc == 0
    assert "reusing Integrator" in again.err and "1 already done" in again.err
    assert summary.stat().st_mtime_ns == stamp
    assert again.out == first.out
    total = json.loads(first.out.strip().splitlines()[-1])
    assert total[f"paper m{C.DEFAULT_MARGIN:g}"]["integrator"]["n"] == 1
    report = json.loads((out / "table2.json").read_text())
    (ep,) = report["episodes"]
    assert ep["scenario"] == "corridor_70" and ep["model_key"] == "integrator"
    assert (out / "table2.md").read_text().count("| Integrator |") == 1
    m = f"m{C.DEFAULT_MARGIN:g}"  # the default margin
    assert (out / f"paths_paper_{m}_corridor_70.png").stat().st_size > 1000
    ep_dir = out / "episodes" / f"paper_{m}" / "corridor_70" / "seed0_integrator"
    assert (ep_dir / "trajectory.csv").is_file() and (ep_dir / "summary.json").is_file()


def test_fit_body_adds_the_one_step_window_for_the_w2_variants() -> None:
    assert fit_body("koopman_pa", ["log_a"]) == {"logs": ["log_a"],
                                                  "model": MODELS["koopman_pa"][1]}
    w2 = fit_body("koopman_pa_w2", ["log_a"])
    assert w2["window"] == 2 and w2["model"] == MODELS["koopman_pa"][1]
    assert MODELS["linear_np_w2"][0] == "Linear NP (w=2)"
