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
from sim_client.experiments.bench_nav import (
    aggregate,
    family_markdown,
    family_tables,
    map_name,
    markdown,
    tables,
)
from sim_client.experiments.common import MODELS, fit_body
from sim_client.experiments.demo import local_service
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


def test_family_tables_count_stuck_falls_and_list_every_failure_with_its_cause() -> None:
    def gen(fam: str, seed: int, outcome: str, contacts: int = 0, fell: bool = False,
            viol: float = 0.0) -> dict[str, Any]:
        e = _ep("se2_koopman", f"{fam}_{seed:04d}", outcome == "goal_reached" and not fell,
                contacts, viol, margin=0.03)
        e.update(outcome=outcome, fell=fell, family=fam, seed=0, footprint="g1_measured",
                 cause=None if e["collision_free_success"] else f"{outcome} {contacts}")
        return e

    eps = [gen("lz", 0, "goal_reached"), gen("lz", 1, "stuck"),
           gen("lz", 2, "goal_reached", contacts=4, viol=0.01),
           gen("maze", 0, "fell", fell=True), gen("maze", 1, "goal_reached"),
           _ep("se2_koopman", "corridor_70", True)]
    fams = {r["family"]: r for r in family_tables(eps)}
    lz, mz = fams["lz"], fams["maze"]
    assert (lz["n"], lz["maps"], lz["stuck"], lz["falls"]) == (3, 3, 1, 0)
    assert lz["success"] == pytest.approx(2 / 3) and lz["collision_free"] == pytest.approx(1 / 3)
    assert lz["max_violation"] == 0.01
    assert [f["map"] for f in lz["failures"]] == ["lz_0001", "lz_0002"]
    assert mz["falls"] == 1 and mz["failures"][0]["cause"] == "fell 0"
    # the built-in map stays in Table II, the generated ones do not
    (t,) = tables(eps)
    assert t["maps"] == ["corridor_70"]
    md = family_markdown({"command": "koopnav-sim bench-nav --family lz,maze", "model_ids":
                          {"se2_koopman": "mdl_x"}, "families": list(fams.values()),
                          "wall_s": 2.0})
    assert "| lz | g1_measured | 0.03 | SE2-Koopman PA | 3 | 3 | 66.7 % | 33.3 % | 1 | 0 |" in md
    assert "- lz lz_0001 seed 0" in md and "stuck 0" in md and "Table II" in md
    assert map_name("out/maps/lz/lz_0003.json") == "lz_0003" and map_name("maze_90") == "maze_90"


@pytest.mark.sim
def test_bench_nav_smoke_one_pair_integrator(assets_dir: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    logs = integrator_logs(tmp_path / "logs")
    out = tmp_path / "bench"
    argv = ["bench-nav", "--out", str(out), "--models", "integrator", "--maps", "corridor_70",
            "--pairs-corridor", "1", "--footprints", "paper", "--margin", "0", "--logs", str(logs),
            "--assets", str(assets_dir), "--no-progress"]
    with local_service(tmp_path / "store") as url:
        rc = main([*argv, "--server", url])
        first = capsys.readouterr()
        assert rc == 0, first.err
        summary = out / "episodes" / "paper_m0" / "corridor_70" / "seed0_integrator" / \
            "summary.json"
        stamp = summary.stat().st_mtime_ns
        # Run again: the model (models.json) and the finished episode are reused, not redone.
        assert main([*argv, "--server", url]) == 0
        again = capsys.readouterr()
    assert rc == 0
    assert "reusing Integrator" in again.err and "1 already done" in again.err
    assert summary.stat().st_mtime_ns == stamp
    assert again.out == first.out
    total = json.loads(first.out.strip().splitlines()[-1])
    assert total["paper m0"]["integrator"]["n"] == 1
    report = json.loads((out / "table2.json").read_text())
    (ep,) = report["episodes"]
    assert ep["scenario"] == "corridor_70" and ep["model_key"] == "integrator"
    assert (out / "table2.md").read_text().count("| Integrator |") == 1
    assert (out / "paths_paper_m0_corridor_70.png").stat().st_size > 1000
    ep_dir = out / "episodes" / "paper_m0" / "corridor_70" / "seed0_integrator"
    assert (ep_dir / "trajectory.csv").is_file() and (ep_dir / "summary.json").is_file()


@pytest.mark.sim
def test_bench_nav_family_smoke_one_generated_map(assets_dir: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """``--family doors --count 1``: the map is written, run once, reported per family with
    its verdict; Table II has no generated map in it."""
    logs = integrator_logs(tmp_path / "logs")
    out = tmp_path / "bench"
    with local_service(tmp_path / "store") as url:
        rc = main(["bench-nav", "--server", url, "--out", str(out), "--family", "doors",
                   "--count", "1", "--family-seed", "7", "--models", "integrator",
                   "--logs", str(logs), "--margin", "0.03", "--assets", str(assets_dir),
                   "--no-progress"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert (out / "maps" / "doors" / "doors_0007.json").is_file()
    fam = json.loads((out / "family.json").read_text())
    (row,) = fam["families"]
    assert (row["family"], row["footprint"], row["n"], row["maps"]) == \
        ("doors", "g1_measured", 1, 1)
    (ep,) = fam["episodes"]
    assert ep["scenario"] == "doors_0007" and ep["family"] == "doors" and ep["verdict"]
    assert (ep["cause"] is None) == ep["collision_free_success"]
    assert len(row["failures"]) == (0 if ep["collision_free_success"] else 1)
    md = (out / "family.md").read_text()
    assert "| doors | g1_measured | 0.03 | Integrator | 1 | 1 |" in md
    assert ep["seed"] == 7  # the map's own start draw: seed0 + map seed x pairs
    # the default footprint names the figure (a generated map's own is the same)
    assert (out / "paths_g1_measured_m0.03_doors_0007.png").stat().st_size > 1000
    assert json.loads(cap.out.strip().splitlines()[-1])["doors g1_measured m0.03"][
        "integrator"]["n"] == 1


def test_generated_maps_get_their_own_start_draws() -> None:
    from sim_client.experiments.bench_nav import BenchNavConfig

    files = ("o/maps/lz/lz_0003.json", "o/maps/lz/lz_0004.json", "o/maps/maze/maze_0003.json",
             "o/maps/maze/maze_0004.json")
    cfg = BenchNavConfig(server="x", out=Path("o"), maps=("corridor_70", *files),
                         generated=files, count=2, family_seed=3, pairs_generated=2, seed0=10,
                         pairs_corridor=3)
    assert cfg.pair_seeds("corridor_70") == [10, 11, 12]
    assert cfg.pair_seeds(files[0]) == [16, 17] and cfg.pair_seeds(files[1]) == [18, 19]
    assert cfg.pair_seeds(files[2]) == [16, 17]  # the same map seed in another family


def test_fit_body_adds_the_one_step_window_for_the_w2_variants() -> None:
    assert fit_body("koopman_pa", ["log_a"]) == {"logs": ["log_a"],
                                                  "model": MODELS["koopman_pa"][1]}
    w2 = fit_body("koopman_pa_w2", ["log_a"])
    assert w2["window"] == 2 and w2["model"] == MODELS["koopman_pa"][1]
    assert MODELS["linear_np_w2"][0] == "Linear NP (w=2)"
