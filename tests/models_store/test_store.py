"""The store: atomic writes, checksums per item, safe ids, and restart = reopen the same root."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from models_store import CorruptObject, ObjectNotFound, Store
from models_store.store import write_atomic
from service.koopman.trajectory import Trajectory
from service.logs import load_trajectory, log_meta, store_log
from tests.helpers import synthetic_trajectory


@pytest.fixture()
def store(tmp_path: Path) -> Store:
    return Store(tmp_path / "store")


def _model(store: Store, label: str = "m") -> dict:
    arrays = {"A": np.eye(3), "B": np.ones((3, 2)), "kind": np.array("koopman")}
    meta = {"kind": "koopman", "label": label, "dt": 0.5, "A": np.eye(3), "B": np.ones((3, 2))}
    return store.put_model(arrays, meta)


def test_log_round_trip_and_meta(store: Store) -> None:
    traj = synthetic_trajectory(1, duration=5.0)
    meta = store.put_log(traj.to_arrays(), log_meta(traj, "a.csv"))  # plain data in ...
    assert meta["id"].startswith("log_") and meta["samples"] == traj.samples
    assert meta["has_phase"] is True and meta["filename"] == "a.csv"
    back = Trajectory.from_arrays(store.load_log_arrays(meta["id"]))  # ... and out
    np.testing.assert_array_equal(back.state, traj.state)
    np.testing.assert_array_equal(back.phase, traj.phase)
    assert store.get_log_meta(meta["id"]) == meta


def test_model_round_trip_matrices_kept_out_of_sidecar(store: Store) -> None:
    meta = _model(store)
    assert "A" not in meta and "B" not in meta
    assert "A" not in json.loads((store.root / "models" / f"{meta['id']}.json").read_text())
    arrays = store.load_model_arrays(meta["id"])
    np.testing.assert_array_equal(arrays["A"], np.eye(3))
    assert str(arrays["kind"]) == "koopman"
    assert store.load_model_matrices(meta["id"])["B"] == [[1.0, 1.0]] * 3
    with np.load(store.root / "models" / f"{meta['id']}.npz", allow_pickle=False) as npz:
        assert set(npz.files) == {"A", "B", "kind"}


def test_object_arrays_refused_and_nothing_written(store: Store) -> None:
    with pytest.raises(TypeError):
        store.put_model({"x": np.array([object()])}, {"kind": "koopman"})
    assert list((store.root / "models").iterdir()) == []


def test_nan_in_meta_becomes_null(store: Store) -> None:
    meta = store.put_model({"A": np.eye(2)}, {"metrics": {"rmse": float("nan")}, "dt": 0.5})
    assert store.get_model_meta(meta["id"])["metrics"]["rmse"] is None


def test_write_atomic_replaces_and_leaves_no_temp(tmp_path: Path) -> None:
    target = tmp_path / "x.json"
    write_atomic(target, b"one")
    write_atomic(target, b"two")
    assert target.read_bytes() == b"two"
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_failed_write_keeps_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "x.json"
    write_atomic(target, b"old")

    def boom(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        write_atomic(target, b"new")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_crash_before_sidecar_leaves_no_object(
    store: Store, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The sidecar is the commit marker: a payload without it is invisible and cleaned up."""
    import models_store.store as mod

    real = mod.write_atomic

    def crash_on_sidecar(path: Path, data: bytes) -> None:
        if path.suffix == ".json" and path.name.count(".") == 1:
            raise OSError("power cut")
        real(path, data)

    monkeypatch.setattr(mod, "write_atomic", crash_on_sidecar)
    with pytest.raises(OSError):
        store_log(store, synthetic_trajectory(2, duration=2.0), "x.csv")
    monkeypatch.setattr(mod, "write_atomic", real)
    assert store.list_logs().items == [] and store.list_logs().corrupt == []
    # the failed put removes the payload it wrote; a real power cut would leave it for the
    # start-up cleanup, which removes it the same way
    store.cleanup()
    assert list((store.root / "logs").iterdir()) == []


def test_corruption_detected_for_that_item_only(store: Store) -> None:
    good = store_log(store, synthetic_trajectory(1, duration=2.0), "good.csv")
    bad = store_log(store, synthetic_trajectory(2, duration=2.0), "bad.csv")
    m_good, m_bad = _model(store, "good"), _model(store, "bad")
    store.list_logs()  # warm the verification cache: corruption must still be seen
    for kind, item in (("logs", bad), ("models", m_bad)):
        path = store.root / kind / f"{item['id']}.npz"
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))
        os.utime(path, ns=(1, 1))  # even with an odd mtime the size/mtime key changes
    with pytest.raises(CorruptObject):
        store.load_log_arrays(bad["id"])
    with pytest.raises(CorruptObject):
        store.load_model_arrays(m_bad["id"])
    assert load_trajectory(store, good["id"]).samples == good["samples"]
    logs = store.list_logs()
    assert [m["id"] for m in logs.items] == [good["id"]]
    assert [c["id"] for c in logs.corrupt] == [bad["id"]]
    models = store.list_models()
    assert [m["id"] for m in models.items] == [m_good["id"]]
    assert [c["id"] for c in models.corrupt] == [m_bad["id"]]


def test_corrupt_sidecar_and_matrices(store: Store) -> None:
    a, b = _model(store, "a"), _model(store, "b")
    (store.root / "models" / f"{a['id']}.json").write_text("{not json")
    (store.root / "models" / f"{b['id']}.matrices.json").write_text('{"A": [[0]]}')
    with pytest.raises(CorruptObject):
        store.get_model_meta(a["id"])
    with pytest.raises(CorruptObject):
        store.load_model_matrices(b["id"])
    assert {c["id"] for c in store.list_models().corrupt} == {a["id"], b["id"]}


@pytest.mark.parametrize(
    "bad_id",
    ["../x", "log_../../etc", "log_0123456789ab/../x", "LOG_0123456789AB", "log_123", "", "/etc"],
)
def test_path_like_ids_refused(store: Store, bad_id: str) -> None:
    for fn in (store.get_log_meta, store.load_log_arrays, store.delete_log):
        with pytest.raises(ObjectNotFound):
            fn(bad_id)
    with pytest.raises(ObjectNotFound):
        store.get_model_meta(bad_id)
    with pytest.raises(ObjectNotFound):
        store.get_job(bad_id)


def test_wrong_prefix_refused(store: Store) -> None:
    meta = store_log(store, synthetic_trajectory(1, duration=2.0), None)
    with pytest.raises(ObjectNotFound):
        store.get_model_meta(meta["id"])  # a log id is not a model id
    with pytest.raises(ObjectNotFound):
        store.get_log_meta("log_000000000000")


def test_delete(store: Store) -> None:
    log = store_log(store, synthetic_trajectory(1, duration=2.0), None)
    mdl = _model(store)
    store.delete_log(log["id"])
    store.delete_model(mdl["id"])
    for kind in ("logs", "models"):
        assert list((store.root / kind).iterdir()) == []
    with pytest.raises(ObjectNotFound):
        store.delete_log(log["id"])
    with pytest.raises(ObjectNotFound):
        store.get_model_meta(mdl["id"])


def test_jobs_create_update_terminal_is_sticky(store: Store) -> None:
    job = store.create_job("fit", {"logs": ["log_0123456789ab"]})
    assert job["status"] == "queued" and job["progress"] == 0.0
    store.update_job(job["id"], status="running", progress=0.5)
    store.update_job(job["id"], status="failed", error="boom")
    after = store.update_job(job["id"], status="running", progress=0.9)  # late worker write
    assert after["status"] == "failed" and after["error"] == "boom"
    assert store.get_job(job["id"])["progress"] == 0.5


def test_restart_lists_everything_in_created_order(tmp_path: Path) -> None:
    first = Store(tmp_path)
    logs = [store_log(first, synthetic_trajectory(i, duration=2.0), f"{i}.csv") for i in range(3)]
    models = [_model(first, str(i)) for i in range(2)]
    job = first.create_job("sweep", {"logs": [logs[0]["id"]]})
    again = Store(tmp_path)  # a new process on the same root
    assert [m["id"] for m in again.list_logs().items] == [m["id"] for m in logs]
    assert [m["id"] for m in again.list_models().items] == [m["id"] for m in models]
    assert [j["id"] for j in again.list_jobs().items] == [job["id"]]
    assert load_trajectory(again, logs[2]["id"]).samples == logs[2]["samples"]


def test_cleanup_removes_orphans_of_every_payload_kind(store: Store) -> None:
    kept = _model(store)
    for name in ("mdl_0123456789ab.npz", "mdl_0123456789ab.matrices.json", ".x.json.abc.tmp"):
        (store.root / "models" / name).write_bytes(b"half")
    assert store.cleanup() == 3
    assert store.get_model_meta(kept["id"])["id"] == kept["id"]
    assert store.load_model_matrices(kept["id"])["A"] is not None


# ---------------------------------------------------------------- a store shared by replicas


def test_owner_lock_exclusive_or_shared(tmp_path: Path) -> None:
    from models_store import StoreLocked

    a, b, solo = Store(tmp_path), Store(tmp_path), Store(tmp_path)
    a.acquire_owner(shared=True)
    b.acquire_owner(shared=True)  # replicas and workers coexist
    with pytest.raises(StoreLocked, match="in use by another koopnav server"):
        solo.acquire_owner()
    a.release_owner()
    b.release_owner()
    solo.acquire_owner()
    with pytest.raises(StoreLocked, match="owned by a single-machine koopnav server"):
        a.acquire_owner(shared=True)
    solo.release_owner()


def test_an_object_deleted_while_read_is_not_found_not_corrupt(store: Store) -> None:
    meta = store.put_model({"A": np.eye(2)}, {"kind": "linear"})
    other = Store(store.root)  # another replica
    store.delete_model(meta["id"])
    with pytest.raises(ObjectNotFound):
        other.delete_model(meta["id"])  # the second of two racing deletes: 404, not 500
    # the race itself: the sidecar read, then the payloads deleted under the reader
    meta = store.put_model({"A": np.eye(2)}, {"kind": "linear"})
    real = Store._read_sidecar

    def read_then_lose(self: Store, kind: str, item_id: str) -> dict[str, object]:
        out = real(self, kind, item_id)
        store.delete_model(item_id)  # another replica deletes between the two reads
        return out

    Store._read_sidecar = read_then_lose  # type: ignore[method-assign]
    try:
        with pytest.raises(ObjectNotFound):
            other.get_model_meta(meta["id"])
    finally:
        Store._read_sidecar = real  # type: ignore[method-assign]
    assert other.list_models().corrupt == []


def test_two_racing_deletes_one_wins_one_is_not_found(store: Store,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    meta = store.put_model({"A": np.eye(2)}, {"kind": "linear"})
    sidecar = store.root / "models" / f"{meta['id']}.json"
    real = json.loads
    fired: list[bool] = []

    def read_then_lose(data: bytes) -> object:
        out = real(data)
        if not fired and sidecar.exists():
            fired.append(True)
            Store(store.root).delete_model(meta["id"])  # the other replica's delete wins
        return out

    monkeypatch.setattr(json, "loads", read_then_lose)
    with pytest.raises(ObjectNotFound):  # it was a FileNotFoundError: a 500
        store.delete_model(meta["id"])


def test_shared_cleanup_spares_young_leftovers(store: Store) -> None:
    young = store.root / "logs" / "log_0123456789ab.npz"  # another replica's write in progress
    young.write_bytes(b"x")
    old = store.root / "logs" / "log_0123456789ac.npz"
    old.write_bytes(b"x")
    os.utime(old, (0, 0))
    assert store.cleanup(min_age_s=3600) == 1
    assert young.exists() and not old.exists()


def test_job_retry_and_attempt_fencing(store: Store) -> None:
    job = store.create_job("fit", {"logs": []})
    first = store.update_job(job["id"], status="running", attempt=1)
    back = store.update_job(job["id"], expect={"attempt": 1}, status="queued")
    assert first["status"] == "running" and back["status"] == "queued"  # a queue's retry
    store.update_job(job["id"], expect={"attempt": 1}, status="running", attempt=2)
    late = store.update_job(job["id"], expect={"attempt": 1}, progress=0.9)  # attempt 1's
    assert late["progress"] == 0.0 and late["attempt"] == 2  # refused
    done = store.update_job(job["id"], expect={"attempt": 2}, status="succeeded")
    assert done["status"] == "succeeded"
    assert store.update_job(job["id"], status="queued")["status"] == "succeeded"  # terminal
