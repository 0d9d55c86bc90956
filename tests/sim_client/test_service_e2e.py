"""sim_client against a live service on 127.0.0.1: client errors, fit, bench-predict.

The server is ``python -m service`` in a subprocess on a free port with a temporary store, so
the tests go through real HTTP exactly as a deployment would; every wait is bounded.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest

from sim_client.cli import main
from sim_client.client import ServiceClient, ServiceError, ServiceUnavailable
from tests.helpers import free_port, running_server

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """Base URL of a freshly started service, stopped after the module."""
    with running_server(tmp_path_factory.mktemp("store"), {"OMP_NUM_THREADS": "1"}) as url:
        yield url


# --- client error mapping (no simulator needed) ----------------------------------------------


def test_bad_log_becomes_service_error_naming_the_column(server: str, tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    rows = ["t,px,py,yaw,vx,vy,wz,cmd_vx,cmd_vy,cmd_wz"]
    rows += [f"{0.02 * i:.2f},0,0,0,0.1,{'nan' if i == 9 else 0},0,0.1,0,0" for i in range(50)]
    bad.write_text("\n".join(rows) + "\n")
    with ServiceClient(server) as c, pytest.raises(ServiceError) as ei:
        c.upload_log(bad)
    assert ei.value.status == 422 and ei.value.code == "invalid_log"
    assert ei.value.field == "vy" and "'vy'" in str(ei.value)

    missing = tmp_path / "missing.csv"
    missing.write_text("t,px,py,yaw,vx,wz,cmd_vx,cmd_vy,cmd_wz\n0,0,0,0,0,0,0,0,0\n")
    with ServiceClient(server) as c, pytest.raises(ServiceError, match="vy"):
        c.upload_logs([missing])


def test_other_errors_are_mapped(server: str) -> None:
    with ServiceClient(server) as c:
        with pytest.raises(ServiceError) as ei:
            c.model("mdl_000000000000")
        assert ei.value.status == 404 and ei.value.code == "not_found"
        with pytest.raises(ServiceError) as ei:
            c.start_fit({"logs": [], "model": {"poly_degree": 7}})
        assert ei.value.status == 422 and "poly_degree" in (ei.value.field or "")
    with ServiceClient(f"http://127.0.0.1:{free_port()}", timeout=2) as c, pytest.raises(
        ServiceUnavailable, match="cannot reach"
    ):
        c.health()


def test_fit_cli_reports_a_bad_spec(server: str, tmp_path: Path, capsys) -> None:
    (tmp_path / "x.csv").write_text("t\n")
    assert main(["fit", "--server", server, "--logs", str(tmp_path), "--spec", "[1]"]) == 2
    assert "JSON object" in capsys.readouterr().err


# --- with the simulator -------------------------------------------------------------------


@pytest.fixture(scope="module")
def logs(assets_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 short G1 trajectories (12 s each, one per strategy)."""
    d = tmp_path_factory.mktemp("logs")
    rc = main(["collect", "--out", str(d), "--trajectories", "3", "--duration", "12",
               "--strategy", "all", "--seed", "3", "--batch-size", "3", "--assets",
               str(assets_dir), "--no-progress"])
    assert rc == 0
    return d


@pytest.mark.sim
def test_collect_upload_fit_get_model(server: str, logs: Path, tmp_path: Path, capsys) -> None:
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"model": {"kind": "se2_koopman"}, "validation_fraction": 0.34}))
    rc = main(["fit", "--server", server, "--logs", str(logs), "--spec", f"@{spec}",
               "--timeout", "60", "--no-progress"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    model_id = out.out.strip()
    assert model_id.startswith("mdl_") and "rmse_phys=" in out.err
    with ServiceClient(server) as c:
        m = c.model(model_id)
        assert m["kind"] == "se2_koopman" and len(m["log_ids"]) == 3
        assert len(m["metrics"]["rollout_rmse_pos"]) == 12
        states = c.predict(model_id, {"px": 0, "py": 0, "yaw": 0, "vx": 0.3, "vy": 0, "wz": 0,
                                      "phase": 0.1}, [[0.5, 0.0, 0.0]] * 4)
    end = states[-1]["px"]
    assert len(states) == 5 and end is not None and end > 0.3  # walks forward


@pytest.mark.sim
def test_bench_predict_smoke(server: str, logs: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    rc = main(["bench-predict", "--server", server, "--out", str(out), "--logs", str(logs),
               "--mlp-samples", "2000", "--mlp-epochs", "3", "--timeout", "120",
               "--no-progress"])
    assert rc == 0
    for name in ("report.md", "report.json", "rollout.png", "constant_command.png"):
        assert (out / name).stat().st_size > 0, name
    rep = json.loads((out / "report.json").read_text())
    kinds = {r["kind"] for r in rep["leaderboard"]}
    assert kinds == {"koopman", "se2_koopman", "linear", "component_linear", "mlp", "integrator"}
    for label in ("Koopman-PA (Poly3+Cross+Trig)", "Linear-PA", "MLP-PA", "Integrator",
                  "SE2-Koopman-PA (Poly3+Cross+Trig)"):
        c = rep["curves"][label]
        assert len(c["rollout_rmse_pos"]) == 12 and len(c["rollout_rmse_phys_std"]) == 12
        assert len(rep["constant_command"]["models"][label]["px"]) == 13
    assert rep["sweep"]["request"]["model"]["max_train_samples"] == 2000
    md = (out / "report.md").read_text()
    assert "Table I" in md and "*paper*" in md and ("PASS" in md or "FAIL" in md)
    assert len(rep["bar"]["checks"]) == 3
