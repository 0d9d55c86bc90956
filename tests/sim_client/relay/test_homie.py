"""HOMIE backend over real LCM on loopback: the commands, then the zeros when stale.

LCM's UDP multicast works on this machine's loopback with ``ttl=0``; a random port keeps
parallel runs apart.
"""

from __future__ import annotations

import random
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

lcm = pytest.importorskip("lcm")

from sim_client.relay.base import PoseSample  # noqa: E402
from sim_client.relay.homie import HomieBackend, decode_command, encode_command  # noqa: E402
from sim_client.relay.watchdog import Limits, Watchdog  # noqa: E402


def test_encoding_matches_lcm_gen(tmp_path: Path) -> None:
    gen = shutil.which("lcm-gen") or str(Path(sys.executable).parent / "lcm-gen")
    if not Path(gen).exists():
        pytest.skip("lcm-gen not installed")
    (tmp_path / "c.lcm").write_text("struct command_lcmt { double cmd[4]; }\n")
    subprocess.run([gen, "-p", "c.lcm"], cwd=tmp_path, check=True, capture_output=True)
    sys.path.insert(0, str(tmp_path))
    try:
        from command_lcmt import command_lcmt  # type: ignore[import-not-found]
    finally:
        sys.path.remove(str(tmp_path))
    m = command_lcmt()
    m.cmd = [0.25, -0.1, 0.5, 0.74]
    assert encode_command((0.25, -0.1, 0.5, 0.74)) == m.encode()
    assert decode_command(m.encode()) == (0.25, -0.1, 0.5, 0.74)
    with pytest.raises(ValueError, match="fingerprint"):
        decode_command(encode_command((0, 0, 0, 0), member="other"))


class FreshPose:
    def latest(self) -> PoseSample:
        return PoseSample(time.monotonic(), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    def close(self) -> None:
        pass


def test_lcm_subscriber_sees_commands_then_zeros() -> None:
    url = f"udpm://239.255.76.67:{random.randint(20000, 60000)}?ttl=0"
    got: list[tuple[float, tuple[float, ...]]] = []
    sub = lcm.LCM(url)
    sub.subscribe("pedal_command", lambda ch, data: got.append((time.monotonic(),
                                                                 decode_command(data))))
    done = threading.Event()

    def pump() -> None:
        while not done.is_set():
            sub.handle_timeout(20)

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    be = HomieBackend(url, rate_hz=50.0)
    wd = Watchdog(FreshPose(), be, Limits(vx=(-0.2, 0.3)), deadline_s=0.3)
    try:
        for _ in range(5):
            wd.apply((0.5, 0.1, 0.2), 0.1)  # vx clamped to 0.3
        t_last = time.monotonic()
        time.sleep(0.7)  # no new plan: stale after 0.3 s
        t_close = time.monotonic()
        wd.close("test")
        be.close()
        time.sleep(0.1)
    finally:
        done.set()
        th.join(1.0)
    moving = [(t, c) for t, c in got if any(c[:3])]
    assert moving and all(c == pytest.approx((0.3, 0.1, 0.2, 0.74)) for _, c in moving)
    assert max(t for t, _ in moving) <= t_last + 0.3 + 0.1
    zeros_before_close = [t for t, c in got if not any(c[:3]) and t_last < t < t_close]
    assert len(zeros_before_close) >= 10  # republished at 50 Hz while stale, not once
    assert got[-1][1] == (0.0, 0.0, 0.0, 0.74)
