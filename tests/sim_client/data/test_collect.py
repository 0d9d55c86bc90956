"""Collection end to end: logs in the service's format, same seed same bytes, falls truncated."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sim_client.cli import main
from sim_client.data.collect import LOG_COLUMNS, CollectConfig, simulate_batch
from sim_client.g1 import constants as C
from sim_client.g1.sim import G1BatchSim

pytestmark = pytest.mark.sim

ARGS = [
    "--trajectories",
    "4",
    "--duration",
    "3",
    "--strategy",
    "all",
    "--seed",
    "5",
    "--batch-size",
    "2",
    "--no-progress",
]


@pytest.fixture(scope="module")
def collected(assets_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """The same small run with 1 and with 2 worker processes."""
    out = {}
    for w in (1, 2):
        d = tmp_path_factory.mktemp(f"w{w}")
        rc = main(
            ["collect", "--out", str(d), "--workers", str(w), "--assets", str(assets_dir), *ARGS]
        )
        assert rc == 0
        out[w] = d
    return out


def test_same_seed_same_bytes_for_any_worker_count(collected: dict[int, Path]) -> None:
    a, b = collected[1], collected[2]
    names = sorted(p.name for p in a.glob("traj_*"))
    assert names == sorted(p.name for p in b.glob("traj_*")) and len(names) == 8
    for n in names:
        assert (a / n).read_bytes() == (b / n).read_bytes(), n


def test_logs_pass_the_service_validation(collected: dict[int, Path]) -> None:
    from service.logs import parse_log

    d = collected[1]
    cfg_ranges = json.loads((d / "summary.json").read_text())["config"]["commands"]
    for csv in sorted(d.glob("traj_*.csv")):
        traj = parse_log(csv.read_bytes(), csv.name, max_samples=100_000)
        assert traj.has_phase and abs(traj.rate_hz - C.POLICY_HZ) < 1e-6
        assert traj.samples == round(3.0 / C.POLICY_DT) + 1
        # The log's own invariants: t is simulated time, phase its gait clock.
        assert traj.phase is not None
        steps = np.rint(traj.t / C.SIM_DT).astype(np.int64)
        np.testing.assert_allclose(traj.t, steps * C.SIM_DT, atol=1e-9)
        np.testing.assert_allclose(
            traj.phase, (steps % C.PHASE_PERIOD_STEPS) / C.PHASE_PERIOD_STEPS, atol=1e-9
        )
        assert np.all(np.abs(np.diff(traj.state[:, 2])) < np.pi)  # yaw unwrapped
        for j, key in enumerate(("vx", "vy", "wz")):
            lo, hi = cfg_ranges[key]
            assert np.all(traj.command[:, j] >= lo) and np.all(traj.command[:, j] <= hi)
        meta = json.loads(csv.with_suffix(".json").read_text())
        assert meta["columns"] == list(LOG_COLUMNS) and meta["fell"] is False
        assert csv.read_text().splitlines()[0] == ",".join(LOG_COLUMNS)


def test_summary(collected: dict[int, Path]) -> None:
    s = json.loads((collected[2] / "summary.json").read_text())
    assert s["trajectories"] == 4 and s["falls"] == 0 and s["fall_rate"] == 0.0
    assert s["by_strategy"] == {
        k: {"trajectories": v, "falls": 0}
        for k, v in {"linear": 1, "normal": 1, "uniform": 2}.items()
    }
    assert s["real_time_factor"] > 0 and s["workers"] == 2


def test_fall_ends_the_episode_and_truncates_the_log(
    assets_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Force a fall (threshold just under the walking height) on one robot of the batch."""
    cfg = CollectConfig(
        trajectories=2, duration_s=4.0, seed=0, settle_s=0.2, fall_margin_s=0.2, min_samples=1
    )
    normal = simulate_batch([0, 1], cfg, assets_dir)
    assert not any(r.meta["fell"] for r in normal)

    real_readout = G1BatchSim.readout

    def readout(self: G1BatchSim):
        r = real_readout(self)
        # Robot 0 "falls" once its clock passes 2.0 s; robot 1 never.
        r.fallen[0] |= r.t[0] >= 2.0 - 1e-9
        return r

    monkeypatch.setattr(G1BatchSim, "readout", readout)
    res = simulate_batch([0, 1], cfg, assets_dir)
    fell, ok = res[0], res[1]
    assert fell.meta["fell"] and fell.meta["fall_time_s"] == pytest.approx(2.0)
    # Rows stop fall_margin_s before the fall tick; nothing at or after it.
    assert fell.rows[-1, 0] == pytest.approx(2.0 - 0.2 - C.POLICY_DT)
    np.testing.assert_array_equal(fell.rows, normal[0].rows[: len(fell.rows)])
    # The other robot of the batch is unaffected by its neighbour's episode ending.
    assert not ok.meta["fell"]
    np.testing.assert_array_equal(ok.rows, normal[1].rows)
