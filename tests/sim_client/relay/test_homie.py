"""HOMIE backend over real LCM on loopback: our encoding against ``lcm-gen``'s for HOMIE's
``command_lcmt``, a receiver in HOMIE's style (vendor venv, its own process) that must survive
our traffic, and the commands, then the zeros when stale.

LCM's UDP multicast works on this machine's loopback with ``ttl=0``; a random port keeps
parallel runs apart.
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

lcm = pytest.importorskip("lcm")

from sim_client.relay.base import PoseSample  # noqa: E402
from sim_client.relay.homie import HomieBackend, decode_command, encode_command  # noqa: E402
from sim_client.relay.watchdog import Limits, Watchdog  # noqa: E402
from tests.sim_client.relay.vendor import SIDE, lcm_gen, vendor_python  # noqa: E402

HOMIE_LCM = "struct command_lcmt { double command[4]; }\n"  # HOMIE's type (issue 12)


def _generate(tmp: Path) -> Path:
    """``lcm-gen -p`` of HOMIE's struct into ``tmp/gen``; the folder."""
    gen = tmp / "gen"
    gen.mkdir()
    (gen / "command_lcmt.lcm").write_text(HOMIE_LCM)
    subprocess.run([lcm_gen(), "-p", "command_lcmt.lcm"], cwd=gen, check=True,
                   capture_output=True)
    return gen


def test_encoding_matches_lcm_gen(tmp_path: Path) -> None:
    sys.path.insert(0, str(_generate(tmp_path)))
    try:
        from command_lcmt import command_lcmt  # type: ignore[import-not-found]
    finally:
        sys.path.pop(0)
    m = command_lcmt()
    m.command = [0.25, -0.1, 0.5, 0.74]
    assert encode_command((0.25, -0.1, 0.5, 0.74)) == m.encode()
    assert decode_command(m.encode()) == (0.25, -0.1, 0.5, 0.74)
    # the fingerprint HOMIE's deploy program expects, as measured in issue 12
    assert command_lcmt._get_packed_fingerprint() == (0xA0F4525D5254AFA0).to_bytes(8, "big")
    with pytest.raises(ValueError, match="fingerprint"):
        decode_command(encode_command((0, 0, 0, 0), member="cmd"))
    with pytest.raises(ValueError):  # what killed HOMIE's receive thread
        command_lcmt.decode(encode_command((0, 0, 0, 0), member="cmd"))


def _homie_receiver(tmp: Path, member: str) -> dict[str, Any]:
    """A HOMIE-style receiver (vendor venv, its own process) listening while our backend
    drives through the watchdog: clamped commands, a stale period, close. Its report."""
    url = f"udpm://239.255.76.67:{random.randint(20000, 60000)}?ttl=0"
    gen = _generate(tmp)
    rx = subprocess.Popen([vendor_python(), str(SIDE / "homie_receiver.py"), "--url", url,
                           "--gen-dir", str(gen), "--seconds", "2.5"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert rx.stdout is not None and rx.stdout.readline().strip() == "ready"
        be = HomieBackend(url, rate_hz=50.0, member=member)
        wd = Watchdog(FreshPose(), be, Limits(vx=(-0.2, 0.3)), deadline_s=0.3)
        for _ in range(5):
            wd.apply((0.5, 0.1, 0.2), 0.1)
        time.sleep(0.5)  # stale: zeros at 50 Hz
        wd.close("test")
        be.close()
        out, _ = rx.communicate(timeout=20)
    finally:
        if rx.poll() is None:
            rx.kill()
            rx.wait()
    return dict(json.loads(out.strip().splitlines()[-1]))


def test_homie_style_receiver_stays_alive_across_our_traffic(tmp_path: Path) -> None:
    r = _homie_receiver(tmp_path, member="command")
    assert r["alive"] and not r["died"], r["died"]
    moving = [c for c in r["commands"] if any(c[:3])]
    assert len(moving) >= 5
    assert all(c == pytest.approx([0.3, 0.1, 0.2, 0.74]) for c in moving)
    assert len(r["commands"]) - len(moving) >= 10  # the zeros while stale, decoded too
    assert r["commands"][-1] == [0.0, 0.0, 0.0, 0.74]


def test_a_foreign_member_name_kills_the_homie_style_receiver(tmp_path: Path) -> None:
    """The old default (``cmd``) against the same receiver: its thread dies on the first
    message, which is what the receiver test above would see if our encoding drifted."""
    r = _homie_receiver(tmp_path, member="cmd")
    assert not r["alive"] and r["commands"] == []
    assert any("ValueError" in d for d in r["died"]), r["died"]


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
