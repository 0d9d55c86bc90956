"""ROS 2 bags -> Trajectory (service/bags.py), on bags written by rosbags itself."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.bag_guard import BagLimits
from service.bags import BagTopics, bag_storage, parse_bag
from service.errors import LogFormatError
from service.logs import parse_log
from tests.helpers import bag_bytes, csv_bytes, synthetic_trajectory

MAX = 1_000_000


def limits(max_samples: int = MAX) -> BagLimits:
    return BagLimits(max_samples=max_samples, max_messages=MAX, max_decompressed_bytes=1 << 28)


def _wrapped(a: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * a))


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("cmd_type", ["geometry_msgs/msg/Twist",
                                      "geometry_msgs/msg/TwistStamped"])
def test_a_bag_gives_the_same_trajectory_as_its_csv(tmp_path: Path, storage: str,
                                                    cmd_type: str) -> None:
    traj = synthetic_trajectory(1, duration=6.0)
    data = bag_bytes(traj, tmp_path, storage=storage, cmd_type=cmd_type)
    assert bag_storage(data) == storage
    got = parse_bag(data, BagTopics(), limits())
    ref = parse_log(csv_bytes(traj), "x.csv", max_samples=MAX)
    assert got.samples == ref.samples and got.rate_hz == pytest.approx(50.0)
    np.testing.assert_allclose(got.t, ref.t - ref.t[0], atol=1e-9)
    np.testing.assert_allclose(got.state[:, [0, 1, 3, 4, 5]], ref.state[:, [0, 1, 3, 4, 5]],
                               atol=1e-9)
    np.testing.assert_allclose(_wrapped(got.state[:, 2] - ref.state[:, 2]), 0.0, atol=1e-9)
    np.testing.assert_allclose(got.command, ref.command, atol=1e-12)
    assert got.phase is not None and ref.phase is not None
    # Float32 on the wire; compared on the circle (0.99999 and 0.0 are neighbours)
    np.testing.assert_allclose(_wrapped(2 * np.pi * (got.phase - ref.phase)), 0.0, atol=1e-5)


def test_resampling_interpolates_the_pose_and_holds_the_command(tmp_path: Path) -> None:
    traj = synthetic_trajectory(2, duration=4.0, rate=50.0)
    got = parse_bag(bag_bytes(traj, tmp_path), BagTopics(rate_hz=20.0), limits())
    assert got.rate_hz == pytest.approx(20.0)
    assert got.samples == 81  # 4 s at 20 Hz, both ends included
    # every other 20 Hz sample (t = 0.1 s, 0.2 s, ...) lands on a 50 Hz sample (2.5 k)
    k = np.arange(0, 81, 2)
    np.testing.assert_allclose(got.state[k, 0], traj.state[(k * 2.5).astype(int), 0],
                               atol=1e-9)
    mid = 1  # t = 0.05 s: halfway between the 50 Hz samples 2 and 3
    np.testing.assert_allclose(got.state[mid, 0], traj.state[2:4, 0].mean(), atol=1e-9)
    # zero-order hold: the command at t = 0.05 s is the one received at 0.04 s
    np.testing.assert_allclose(got.command[mid], traj.command[2])


def test_topics_are_found_by_type_or_named(tmp_path: Path) -> None:
    traj = synthetic_trajectory(3, duration=3.0)
    data = bag_bytes(traj, tmp_path, odom="/robot/odom", cmd="/robot/cmd", phase="/clock_phase",
                     extra_topics=[("/other/odom", "nav_msgs/msg/Odometry")])
    with pytest.raises(LogFormatError) as e:
        parse_bag(data, BagTopics(), limits())
    assert e.value.field == "odom_topic"
    assert "/robot/odom (nav_msgs/msg/Odometry)" in e.value.message  # the topics are listed
    got = parse_bag(data, BagTopics(odom="/robot/odom"), limits())
    assert got.has_phase  # the one Float topic named *phase*
    with pytest.raises(LogFormatError) as e:
        parse_bag(data, BagTopics(odom="/nope"), limits())
    assert e.value.field == "odom_topic" and "no topic '/nope'" in e.value.message
    with pytest.raises(LogFormatError) as e:
        parse_bag(data, BagTopics(odom="/robot/odom", cmd="/robot/odom"), limits())
    assert e.value.field == "cmd_topic" and "Twist" in e.value.message
    no_phase = bag_bytes(traj, tmp_path, phase=None)
    assert not parse_bag(no_phase, BagTopics(), limits()).has_phase


def test_a_dropout_in_the_odometry_is_refused_naming_the_time(tmp_path: Path) -> None:
    traj = synthetic_trajectory(4, duration=4.0)
    data = bag_bytes(traj, tmp_path, drop=slice(100, 110))  # 0.22 s missing at t = 2 s
    with pytest.raises(LogFormatError) as e:
        parse_bag(data, BagTopics(), limits())
    assert e.value.field == "odom_topic"
    assert "gap at t=1.980 s" in e.value.message


def test_caps_and_bad_files(tmp_path: Path) -> None:
    traj = synthetic_trajectory(5, duration=3.0)
    data = bag_bytes(traj, tmp_path)
    with pytest.raises(LogFormatError) as e:
        parse_bag(data, BagTopics(), limits(100))
    assert e.value.field == "odom_topic" and "at most 100" in e.value.message
    with pytest.raises(LogFormatError) as e:
        parse_bag(data, BagTopics(rate_hz=1000.0), limits(2000))
    assert e.value.field == "file"  # 3 s at 1 kHz > 2000 samples
    with pytest.raises(LogFormatError) as e:
        parse_bag(data[: len(data) // 2], BagTopics(), limits())
    assert e.value.field == "file"
    with pytest.raises(LogFormatError) as e:
        parse_bag(b"SQLite format 3\x00" + b"\x00" * 100, BagTopics(), limits())
    assert e.value.field == "file" and "unreadable" in e.value.message
    with pytest.raises(LogFormatError) as e:
        parse_bag(b"t,px\n", BagTopics(), limits())
    assert e.value.field == "file"


def test_csv_validation_applies_to_bags(tmp_path: Path) -> None:
    bad = synthetic_trajectory(6, duration=3.0).to_arrays()
    bad["vx"][10] = np.nan
    from service.koopman.trajectory import Trajectory

    traj = Trajectory.from_arrays(bad)
    with pytest.raises(LogFormatError) as e:
        parse_bag(bag_bytes(traj, tmp_path), BagTopics(), limits())
    assert e.value.field == "odom_topic" and "non-finite" in e.value.message
