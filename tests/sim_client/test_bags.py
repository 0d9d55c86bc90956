"""sim_client/bags.py: logs and episode recordings as ROS 2 bags (MCAP), opened by the viewer's
own reader library (Foxglove's ``mcap`` with ``mcap-ros2-support``) and by the service."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from service.bag_guard import BagLimits
from service.bags import BagTopics, parse_bag
from sim_client.bags import TOPICS, loop_trace, write_episode, write_log
from sim_client.nav import scenarios as S
from sim_client.nav.loop import NavConfig, run_episode
from tests.helpers import synthetic_trajectory
from tests.sim_client.nav.test_loop import _FakeClient, _Point


def read_recording(path: Path) -> Counter[str]:
    """Messages per topic, every one decoded by mcap's ROS 2 decoder; checks each channel's
    schema is the standard ROS 2 type :data:`sim_client.bags.TOPICS` names."""
    counts: Counter[str] = Counter()
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        for schema, channel, _, msg in reader.iter_decoded_messages():
            assert schema is not None and schema.encoding == "ros2msg"
            assert channel.message_encoding == "cdr"
            assert schema.name == TOPICS[channel.topic], channel.topic
            assert msg is not None
            counts[channel.topic] += 1
    return counts


def _decoded(path: Path, topic: str) -> list[Any]:
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [m for _, _, _, m in reader.iter_decoded_messages(topics=[topic])]


def test_a_log_written_as_a_bag_is_the_log_the_service_reads(tmp_path: Path) -> None:
    traj = synthetic_trajectory(7, duration=5.0)
    path = write_log(tmp_path / "log.mcap", traj.to_arrays())
    counts = read_recording(path)
    assert counts == {"/odom": traj.samples, "/cmd_vel": traj.samples, "/phase": traj.samples}
    limits = BagLimits(max_samples=10**6, max_messages=10**6, max_decompressed_bytes=1 << 28)
    got = parse_bag(path.read_bytes(), BagTopics(), limits)
    np.testing.assert_allclose(got.state[:, :2], traj.state[:, :2], atol=1e-9)
    np.testing.assert_allclose(got.command, traj.command, atol=1e-12)
    assert not list(tmp_path.glob(".bag-*"))  # the writer's temporary directory is gone
    with pytest.raises(ValueError, match=r"end in \.mcap"):
        write_log(tmp_path / "log.bag", traj.to_arrays())


def test_an_episode_recording_shows_walls_path_predictions_and_contacts(tmp_path: Path) -> None:
    sc = S.load("corridor_70")

    def answers(state: dict[str, Any]) -> dict[str, Any]:
        x = float(state["px"] or 0.0)
        return {"status": "optimal", "commands": [[0.5, 0.0, 0.0]], "solve_ms": 1.0,
                "waypoints": [[0.7, 1.5], [3.0, 1.5]],
                "predicted": [[x + 0.25 * k, 1.5, 0.0] for k in range(1, 5)]}

    robot = _Point()
    ep = run_episode(sc, NavConfig(model_id="m"), _FakeClient(answers), robot, robot, (3.0, 1.5))
    assert ep.summary["outcome"] == "goal_reached"
    trace = loop_trace(ep.trace, ep.plans, sc.obstacles, sc.footprint, (3.0, 1.5))
    trace.states[5:8, -1] = 2  # contact ticks (a robot relay cannot sense them; here: marked)
    path = write_episode(tmp_path / "episode.mcap", trace)
    counts = read_recording(path)
    n = len(ep.trace)
    assert counts["/odom"] == counts["/tf"] == counts["/cmd_vel"] == n
    assert counts["/mpc/predicted"] == counts["/footprint"] == len(ep.plans) == n
    assert counts["/walls"] == counts["/goal"] == counts["/plan"] == 1  # the path never changed
    assert counts["/contacts"] >= 1
    [walls] = _decoded(path, "/walls")
    assert len(walls.markers) == len(sc.obstacles)
    box = sc.obstacles[0]
    assert walls.markers[0].type == 1  # CUBE
    assert walls.markers[0].scale.x == pytest.approx(box["size"][0])
    pred = _decoded(path, "/mpc/predicted")[0]
    assert [p.pose.position.x for p in pred.poses] == pytest.approx(
        [row[0] for row in ep.plans[0]["predicted"]])
    odom = _decoded(path, "/odom")
    assert odom[-1].pose.pose.position.x == pytest.approx(ep.trace[-1][1])
