"""The benchmark report from a synthetic report dict: bar logic, Table I groups, rendering."""

from __future__ import annotations

import json
from pathlib import Path

from sim_client.experiments.predict_report import check_bar, table_groups, write_report

PLOTTED = ["Koopman-PA (Poly3+Cross+Trig)", "Linear-PA", "MLP-PA", "Integrator",
           "SE2-Koopman-PA (Poly3+Cross+Trig)"]


def _row(model: str, kind: str, phase: bool, phys: float) -> dict:
    keys = ("rmse_pos", "rmse_vel", "rmse_px", "rmse_py", "rmse_yaw", "rmse_vx", "rmse_vy",
            "rmse_wz")
    return {"model": model, "kind": kind, "phase": phase, "rmse_phys": phys,
            "train_time_s": 0.1, "lift_dim": 10, "model_id": "mdl_" + model,
            "rollout_rmse_pos_final": 1.0, **dict.fromkeys(keys, phys)}


def _report(final: dict[str, float]) -> dict:
    board = [
        _row("Koopman-PA (Poly1)", "koopman", True, 0.10),
        _row("Koopman-PA (Poly2)", "koopman", True, 0.11),
        _row("Koopman-PA (Poly3)", "koopman", True, 0.12),
        _row("Koopman-PA (Poly3+Cross+Trig)", "koopman", True, 0.13),
        _row("Koopman-NP (Poly1)", "koopman", False, 0.14),
        _row("SE2-Koopman-PA (Poly3+Cross+Trig)", "se2_koopman", True, 0.05),
        _row("Linear-PA", "linear", True, 0.12),
        _row("MLP-PA", "mlp", True, 0.08),
        _row("Integrator", "integrator", False, 0.12),
    ]
    curves = {
        r["model"]: {
            "rollout_rmse_pos": [final.get(r["model"], 1.0) * k / 12 for k in range(1, 13)],
            "rollout_rmse_pos_std": [0.01] * 12,
            "rollout_rmse_phys": [0.1] * 12,
            "rollout_rmse_phys_std": [0.01] * 12,
            "clipping": {"clipped": 3, "spectral_radius_before": 1.2,
                         "frobenius_change": 0.5},
        }
        for r in board
    }
    truth = {k: [0.01 * i for i in range(301)] for k in ("t", "px", "py", "yaw")}
    truth["t"] = [0.02 * i for i in range(301)]
    models = {lbl: {"px": [0.1 * i for i in range(13)], "py": [0.0] * 13, "yaw": [0.0] * 13,
                    "pos_error": [0.01 * i for i in range(13)]} for lbl in PLOTTED}
    return {
        "server": "http://x", "config": {"mlp_samples": 100, "command": "koopnav-sim ..."},
        "dataset": {"dir": "d", "logs": 5, "collection": None},
        "sweep": {"job_id": "job_x", "request": {"dt": 0.5}},
        "leaderboard": board, "curves": curves, "plotted": PLOTTED,
        "structured": "SE2-Koopman-PA (Poly3+Cross+Trig)",
        "constant_command": {"command": {"vx": 0.5, "vy": 0.0, "wz": 0.4, "duration_s": 6.0,
                                         "settle_s": 1.0, "seed": 9},
                             "truth": truth, "steps": 12, "stride": 25, "models": models},
    }


def test_bar_passes_and_fails_on_each_limit() -> None:
    ok = check_bar(_report({"SE2-Koopman-PA (Poly3+Cross+Trig)": 0.12, "Linear-PA": 1.0,
                            "Integrator": 0.3}))
    assert ok["pass"] and [c["pass"] for c in ok["checks"]] == [True, True, True]
    bad = check_bar(_report({"SE2-Koopman-PA (Poly3+Cross+Trig)": 0.18, "Linear-PA": 0.3,
                             "Integrator": 0.17}))
    assert not bad["pass"] and [c["pass"] for c in bad["checks"]] == [True, False, False]


def test_groups_keep_the_papers_model_and_render(tmp_path: Path) -> None:
    groups = dict(table_groups(_report({})["leaderboard"]))
    pa = [r["model"] for r in next(v for k, v in groups.items() if "phase augmented" in k)]
    assert pa[:3] == ["Koopman-PA (Poly1)", "Koopman-PA (Poly2)", "Koopman-PA (Poly3)"]
    assert pa[3].startswith("Koopman-PA (Poly3+Cross+Trig) (paper's choice; rank 4)")
    bar = write_report(_report({"SE2-Koopman-PA (Poly3+Cross+Trig)": 0.1, "Linear-PA": 1.0,
                                "Integrator": 0.3}), tmp_path)
    assert bar["pass"]
    md = (tmp_path / "report.md").read_text()
    assert "*0.1616*" in md and "PASS" in md and "Spectral clipping" not in md.split("##")[1]
    assert json.loads((tmp_path / "report.json").read_text())["bar"]["pass"]
    for png in ("rollout.png", "constant_command.png"):
        assert (tmp_path / png).stat().st_size < 200_000
