"""A ROS 2 bag uploaded to a real server and fitted (POST /v1/logs, POST /v1/fits/upload)."""

from __future__ import annotations

import json
from pathlib import Path

import httpx

from tests.helpers import bag_bytes, csv_bytes, synthetic_trajectory, wait_job


def test_bags_uploaded_with_a_topic_mapping_and_fitted(client: httpx.Client,
                                                       tmp_path: Path) -> None:
    ids = []
    for seed, storage in ((80, "mcap"), (81, "sqlite3")):
        data = bag_bytes(synthetic_trajectory(seed, duration=20.0), tmp_path, storage=storage,
                         odom="/g1/odom", cmd="/g1/cmd_vel",
                         extra_topics=[("/other/odom", "nav_msgs/msg/Odometry")])
        name = "run.mcap" if storage == "mcap" else "run.db3"
        r = client.post("/v1/logs", files={"file": (name, data)},
                        data={"odom_topic": "/g1/odom", "rate_hz": "50"})
        assert r.status_code == 201, r.text
        log = r.json()
        assert log["samples"] == 1001 and log["has_phase"] and log["rate_hz"] == 50.0
        assert log["filename"] == name
        ids.append(log["id"])
    r = client.post("/v1/fits", json={"logs": ids, "model": {"kind": "se2_koopman"},
                                      "window": 8, "validation_fraction": 0.5})
    assert r.status_code == 202, r.text
    job = wait_job(client, r.json()["job_id"])
    assert job["status"] == "succeeded", job["error"]
    model = client.get(f"/v1/models/{job['model_id']}").json()
    assert model["log_ids"] == ids and model["metrics"]["split"] == "validation"


def test_a_bag_without_a_mapping_names_the_field_to_set(client: httpx.Client,
                                                        tmp_path: Path) -> None:
    data = bag_bytes(synthetic_trajectory(82, duration=3.0), tmp_path,
                     extra_topics=[("/other/odom", "nav_msgs/msg/Odometry")])
    r = client.post("/v1/logs", files={"file": ("run.mcap", data)})
    assert r.status_code == 422
    detail = r.json()["detail"]
    assert detail["field"] == "odom_topic" and "/other/odom" in detail["message"]
    r = client.post("/v1/logs", files={"file": ("x.csv", csv_bytes(synthetic_trajectory(83)))},
                    data={"cmd_topic": "/cmd"})
    assert r.status_code == 422 and r.json()["detail"]["field"] == "cmd_topic"


def test_bags_in_one_upload_and_fit_request(client: httpx.Client, tmp_path: Path) -> None:
    files = [("file", (f"b{s}.mcap", bag_bytes(synthetic_trajectory(s, duration=20.0),
                                               tmp_path))) for s in (84, 85)]
    spec = {"model": {"kind": "linear"}, "window": 8, "validation_fraction": 0.5}
    r = client.post("/v1/fits/upload", files=files, data={"spec": json.dumps(spec)})
    assert r.status_code == 202, r.text
    job = wait_job(client, r.json()["job_id"])
    assert job["status"] == "succeeded", job["error"]
    logs = [client.get(f"/v1/logs/{i}").json() for i in r.json()["log_ids"]]
    assert [lg["filename"] for lg in logs] == ["b84.mcap", "b85.mcap"]
    bad = bag_bytes(synthetic_trajectory(86, duration=3.0), tmp_path, drop=slice(50, 60))
    r = client.post("/v1/fits/upload", files=[files[0], ("file", ("bad.mcap", bad))],
                    data={"spec": json.dumps(spec)})
    assert r.status_code == 422
    assert r.json()["detail"]["field"] == "file[1].odom_topic"
