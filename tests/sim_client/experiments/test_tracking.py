"""Open-space path tracking (paper Fig. 6): reference loops, metrics, and one short run.

The geometry is tested against known answers; the smoke test (marked ``sim``) starts the
service on 127.0.0.1 and tracks one lap of the circle with the data-free Integrator through a
``path`` session, then re-runs the benchmark to check that the finished episode is reused.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_client.cli import main
from sim_client.errors import ConfigError
from sim_client.experiments.demo import local_service
from sim_client.experiments.tracking import (
    CIRCLE_SEGMENTS,
    distance_to_polyline,
    loop_length,
    parse_runs,
    ratios,
    reference_loop,
    repeat_laps,
    tracking_markdown,
)
from tests.helpers import integrator_logs


def test_square_and_circle_loops_are_closed_and_start_at_the_origin_heading_x() -> None:
    sq = reference_loop("square", 2.0)
    assert sq[0].tolist() == [0.0, 0.0] and sq[-1].tolist() == [0.0, 0.0]
    assert sq[1].tolist() == [1.0, 0.0]  # first leg along +x
    assert loop_length(sq) == pytest.approx(8.0)
    c = reference_loop("circle", 1.0)
    assert len(c) == CIRCLE_SEGMENTS + 1 and np.allclose(c[0], c[-1])
    assert c[1, 0] > 0 and abs(c[1, 1]) < 0.01  # leaves the origin along +x, turning left
    np.testing.assert_allclose(np.linalg.norm(c - [0.0, 1.0], axis=1), 1.0)
    assert loop_length(c) == pytest.approx(2 * math.pi, rel=1e-3)
    three = repeat_laps(sq, 3)
    assert loop_length(three) == pytest.approx(24.0) and len(three) == 3 * 5 + 1
    with pytest.raises(ConfigError, match="unknown shape"):
        reference_loop("star", 1.0)
    with pytest.raises(ConfigError, match="--laps"):
        repeat_laps(sq, 0)
    with pytest.raises(ConfigError, match="--size"):
        reference_loop("circle", -1.0)


def test_distance_to_polyline_known_answers() -> None:
    sq = reference_loop("square", 2.0)
    pts = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, -0.3], [1.2, 1.0], [2.0, 3.0]])
    np.testing.assert_allclose(distance_to_polyline(pts, sq),
                               [0.0, 1.0, 0.3, 0.2, math.hypot(1.0, 1.0)])


def test_parse_runs_defaults_the_mlp_to_ipopt_and_rejects_bad_pairs() -> None:
    assert parse_runs(["koopman_pa", "mlp_np", "linear_np@osqp"], "daqp") == [
        ("koopman_pa", "daqp"), ("mlp_np", "ipopt"), ("linear_np", "osqp")]
    with pytest.raises(ConfigError, match="mlp_np needs the ipopt solver"):
        parse_runs(["mlp_np@daqp"], "daqp")
    with pytest.raises(ConfigError, match="unknown 'nope'"):
        parse_runs(["nope"], "daqp")
    with pytest.raises(ConfigError, match="twice"):
        parse_runs(["koopman_pa", "koopman_pa@daqp"], "daqp")


def _ep(shape: str, key: str, solver: str, dist: float, ms: float) -> dict[str, Any]:
    return {"shape": shape, "model_key": key, "solver": solver, "label": f"{key} ({solver})",
            "outcome": "goal_reached", "laps": 3.0, "mean_distance": dist,
            "p95_distance": 2 * dist, "max_distance": 3 * dist, "time_s": 60.0,
            "solve_ms": {"mean": ms, "p50": ms, "p99": ms, "max": ms}}


def test_ratios_and_markdown_compare_against_the_papers_koopman() -> None:
    eps = [_ep("square", "koopman_pa", "daqp", 0.05, 2.0),
           _ep("square", "mlp_np", "ipopt", 0.20, 1000.0),
           _ep("circle", "linear_np", "daqp", 0.07, 1.0)]  # no Koopman on the circle
    r = ratios(eps)
    assert set(r) == {"square"}
    assert r["square"]["mlp_np (ipopt)"] == {"distance_vs_koopman": 4.0,
                                             "solve_time_vs_koopman": 500.0}
    md = tracking_markdown({"command": "koopnav-sim bench-track ...", "episodes": eps,
                            "ratios": r, "wall_s": 1.0,
                            "config": {"laps": 3, "speed": 0.4, "horizon": 8,
                                       "replan_hz": 5.0}})
    assert "| square | mlp_np (ipopt) | goal_reached | 3.00 | 0.200 / 0.400 / 0.600 |" in md
    assert "mlp_np (ipopt): 4.0x / 500.0x" in md


@pytest.mark.sim
def test_bench_track_one_lap_of_the_circle(assets_dir: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    logs = integrator_logs(tmp_path / "logs")
    out = tmp_path / "track"
    argv = ["bench-track", "--out", str(out), "--models", "integrator", "--shapes", "circle",
            "--laps", "1", "--logs", str(logs), "--assets", str(assets_dir), "--no-progress"]
    with local_service(tmp_path / "store") as url:
        assert main([*argv, "--server", url]) == 0
        first = capsys.readouterr()
        assert main([*argv, "--server", url]) == 0  # resumes: nothing is re-run
        again = capsys.readouterr()
    res = json.loads(first.out.strip().splitlines()[-1])["circle Integrator (daqp)"]
    assert res["outcome"] == "goal_reached" and res["laps"] == 1.0
    # the Integrator is no perfect model of the G1, but it stays near a 1 m circle
    assert 0.0 < res["mean_distance"] < 0.25
    assert "(reused)" in again.err and again.out == first.out
    report = json.loads((out / "tracking.json").read_text())
    (ep,) = report["episodes"]
    assert ep["statuses"].get("optimal", 0) >= 0.9 * ep["replans"]
    assert ep["solve_ms"]["mean"] > 0 and ep["reference_length_m"] == pytest.approx(6.28, 0.01)
    for png in ("tracking_paths.png", "tracking_distance.png", "tracking_solve_time.png"):
        assert (out / png).stat().st_size > 1000, png
    assert "| circle | Integrator (daqp) | goal_reached | 1.00 |" in \
        (out / "tracking.md").read_text()
