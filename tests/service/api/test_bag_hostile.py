"""Hostile ROS 2 bag uploads against a real server under an address-space cap.

The server runs with its default settings under ``prlimit --as`` (``BOMB_AS_LIMIT``, as the NPZ
bomb tests in test_hostile.py). The bags are written by rosbags and then tampered with (the mcap
library's record writers, or SQLite for sqlite3 bags): each must get a 422 naming the problem,
store nothing, leave the server answering, and leave its peak resident memory (``VmHWM``)
within :data:`RSS_GROWTH` of what it was before the uploads (rosbags alone, without the guard,
took 1 GiB for the zstd bomb and 0.5 GiB for the tiny messages; docs/security.md).
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest

from tests.helpers import (
    BOMB_AS_LIMIT,
    bag_bytes,
    mcap_channel_id,
    mcap_file,
    mcap_records,
    spawn_server,
    sqlite_with_messages,
    stop_server,
    synthetic_trajectory,
    tiny_messages_chunk,
    with_first_chunk,
    zeros_compressed,
)

MiB = 1 << 20
#: the server's peak RSS may grow this much over the whole module (the largest legitimate
#: allocation here: the 93 MB inflated chunk of tiny messages, counted before it is refused)
RSS_GROWTH = 300 * MiB


def _peak_rss(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmHWM in /proc/<pid>/status")


@dataclasses.dataclass
class Server:
    client: httpx.Client
    pid: int
    rss0: int  # peak RSS after start-up

    def still_well(self) -> None:
        """It answers, stored nothing, and its peak RSS grew less than RSS_GROWTH."""
        assert self.client.get("/healthz").status_code == 200
        assert self.client.get("/v1/logs").json()["items"] == []
        grown = _peak_rss(self.pid) - self.rss0
        print(f"peak RSS {self.rss0 / MiB:.0f} MiB at start, grown {grown / MiB:.0f} MiB")
        assert grown < RSS_GROWTH, f"the server's peak RSS grew {grown / MiB:.0f} MiB"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    proc, base = spawn_server(tmp_path_factory.mktemp("store"),
                              prefix=("prlimit", f"--as={BOMB_AS_LIMIT}", "--"))
    try:
        with httpx.Client(base_url=base, timeout=120) as c:
            yield Server(c, proc.pid, _peak_rss(proc.pid))  # prlimit execs it: the same pid
    finally:
        stop_server(proc)


@pytest.fixture(scope="module")
def bag_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("bags")


@pytest.fixture(scope="module")
def bags(bag_dir: Path) -> dict[str, bytes]:
    traj = synthetic_trajectory(11, duration=10.0)
    return {"mcap": bag_bytes(traj, bag_dir),
            "sqlite3": bag_bytes(traj, bag_dir, storage="sqlite3")}


def _tiny(data: bytes) -> bytes:
    odom = mcap_channel_id(data, "/odom")
    return with_first_chunk(data, lambda c: tiny_messages_chunk(c, odom, 3_000_000))


def _u64(data: bytes, at: int, value: int) -> bytes:
    out = bytearray(data)
    struct.pack_into("<Q", out, at, value)
    return bytes(out)


def _bomb(compression: str) -> Callable[[bytes], bytes]:
    """1 GiB of zeros in the first chunk, which still declares its own few hundred kB."""
    return lambda data: with_first_chunk(data, lambda c: dataclasses.replace(
        c, compression=compression, data=zeros_compressed(compression, 1 << 30),
        uncompressed_crc=0))


CASES: dict[str, tuple[Callable[[bytes], bytes], str]] = {
    "zstd bomb": (_bomb("zstd"), "inflates to more than"),
    "lz4 bomb": (_bomb("lz4"), "inflates to more than"),
    "honest 1 GiB chunk": (lambda d: with_first_chunk(d, lambda c: dataclasses.replace(
        c, compression="zstd", data=zeros_compressed("zstd", 1 << 30), uncompressed_crc=0,
        uncompressed_size=1 << 30)), "at most 256 MiB are accepted"),
    "chunk index claims 1.5 GB": (lambda d: with_first_chunk(
        d, lambda c: c, sync_index=False,
        index=lambda i: dataclasses.replace(i, compressed_size=1_500_000_000)),
        "does not match a chunk record"),
    "header claims 1 TiB": (lambda d: _u64(d, 9, 1 << 40), "declares 1024 GiB"),
    "3 million tiny messages": (_tiny, "more than 1000000 messages"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_hostile_mcap_upload_is_refused_with_bounded_memory(
        server: Server, bags: dict[str, bytes], case: str) -> None:
    client = server.client
    tamper, want = CASES[case]
    data = tamper(bags["mcap"])
    assert len(data) < 6 * MiB
    r = client.post("/v1/logs", files={"file": ("run.mcap", data)})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert detail["field"] == "file" and want in detail["message"], detail
    server.still_well()


def test_an_honest_bag_still_goes_in(server: Server, bags: dict[str, bytes]) -> None:
    """Not a server that refuses every bag: the same bag, rewritten by the tampering tool
    without a change, is stored; and a bomb sent to the upload-and-fit path names its file."""
    client = server.client
    again = mcap_file(mcap_records(bags["mcap"]))
    r = client.post("/v1/logs", files={"file": ("run.mcap", again)})
    assert r.status_code == 201, r.text
    assert r.json()["samples"] == 501
    assert client.delete(f"/v1/logs/{r.json()['id']}").status_code == 204
    bomb = CASES["zstd bomb"][0](bags["mcap"])
    r = client.post("/v1/fits/upload", files=[("file", ("a.mcap", again)),
                                              ("file", ("b.mcap", bomb))],
                    data={"spec": '{"model": {"kind": "integrator"}}'})
    assert r.status_code == 422, r.text
    assert r.json()["detail"]["field"] == "file[1].file"
    server.still_well()


def test_a_sqlite_bag_of_a_million_tiny_messages_is_refused(
        server: Server, bags: dict[str, bytes], bag_dir: Path) -> None:
    client = server.client
    data = sqlite_with_messages(bags["sqlite3"], bag_dir, "/odom", 1_100_000)
    r = client.post("/v1/logs", files={"file": ("run.db3", data)})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert detail["field"] == "file", detail
    assert "holds 1101503 messages (all topics together); at most 1000000" in detail["message"]
    server.still_well()

