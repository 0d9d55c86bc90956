"""Log parsing: good CSV/NPZ round-trip; every bad log is a 422 that names the column or row."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.core.config import Settings
from service.errors import LogFormatError
from service.logs import parse_log
from service.main import create_app
from tests.helpers import csv_bytes, npz_bytes, synthetic_trajectory

MAX = 1_000_000


@pytest.fixture(scope="module")
def cols() -> dict[str, np.ndarray]:
    return synthetic_trajectory(3, duration=4.0).to_arrays()


@pytest.fixture()
def client(tmp_path: Path) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(store=tmp_path / "store"))) as c:
        yield c


# ------------------------------------------------------------------ good logs


def test_csv_round_trip(cols: dict[str, np.ndarray]) -> None:
    traj = parse_log(csv_bytes(cols), "log.csv", max_samples=MAX)
    for name, arr in cols.items():
        np.testing.assert_array_equal(traj.to_arrays()[name], arr)
    assert traj.has_phase and traj.samples == len(cols["t"])
    assert traj.rate_hz == pytest.approx(50.0)


def test_npz_round_trip_detected_by_magic(cols: dict[str, np.ndarray]) -> None:
    traj = parse_log(npz_bytes(cols), None, max_samples=MAX)  # no name: zip magic decides
    for name, arr in cols.items():
        np.testing.assert_array_equal(traj.to_arrays()[name], arr)


def test_csv_with_bom_other_order_extra_column_no_phase(cols: dict[str, np.ndarray]) -> None:
    c = {k: v for k, v in cols.items() if k != "phase"}
    c["battery"] = np.ones_like(c["t"])
    order = ("battery", "cmd_wz", "t", "yaw", "px", "py", "vx", "vy", "wz", "cmd_vx", "cmd_vy")
    traj = parse_log(b"\xef\xbb\xbf" + csv_bytes(c, order=order), "x.csv", max_samples=MAX)
    assert not traj.has_phase
    np.testing.assert_array_equal(traj.command[:, 2], cols["cmd_wz"])


def test_good_upload_http(client: TestClient, cols: dict[str, np.ndarray]) -> None:
    r = client.post("/v1/logs", files={"file": ("log.csv", csv_bytes(cols), "text/csv")})
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["samples"] == len(cols["t"]) and body["has_phase"] is True
    assert body["rate_hz"] == pytest.approx(50.0)
    assert body["duration_s"] == pytest.approx(cols["t"][-1] - cols["t"][0])


# ------------------------------------------------------------------ bad logs


def _with(cols: dict[str, np.ndarray], name: str, row: int, value: float) -> dict[str, np.ndarray]:
    """Copy of ``cols`` with ``cols[name][row - 1] = value`` (row is 1-based)."""
    out = {k: v.copy() for k, v in cols.items()}
    out[name][row - 1] = value
    return out


def _csv_cell(cols: dict[str, np.ndarray], name: str, row: int, text: str) -> bytes:
    lines = csv_bytes(cols).decode().splitlines()
    header = lines[0].split(",")
    cells = lines[row].split(",")
    cells[header.index(name)] = text
    lines[row] = ",".join(cells)
    return ("\n".join(lines) + "\n").encode()


def _object_npz(cols: dict[str, np.ndarray]) -> bytes:
    c = dict(cols)
    c["vx"] = np.array([{"a": 1}] * len(cols["t"]), dtype=object)
    return npz_bytes(c)  # allow_pickle defaults to True on save


def _drop_row(cols: dict[str, np.ndarray], row: int) -> dict[str, np.ndarray]:
    return {k: np.delete(v, row - 1) for k, v in cols.items()}


Case = tuple[Callable[[dict[str, np.ndarray]], bytes], str | None, str, tuple[str, ...]]

# (make bytes, filename, expected field, substrings the message must contain)
BAD: dict[str, Case] = {
    "empty": (lambda c: b"", "log.csv", "file", ("empty",)),
    "binary": (lambda c: b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x00", "img.png", "file", ("unreadable",)),
    "npz name, csv content": (lambda c: csv_bytes(c), "log.npz", "file", ("NPZ",)),
    "truncated npz": (lambda c: npz_bytes(c)[:200], "log.npz", "file", ("NPZ",)),
    "json not csv": (lambda c: b'{"t": [1, 2]}', "log.json", "t", ("missing column 't'",)),
    "missing column": (
        lambda c: csv_bytes({k: v for k, v in c.items() if k != "vx"}),
        "log.csv",
        "vx",
        ("missing column 'vx'",),
    ),
    "missing column npz": (
        lambda c: npz_bytes({k: v for k, v in c.items() if k != "cmd_wz"}),
        "log.npz",
        "cmd_wz",
        ("cmd_wz",),
    ),
    "duplicate column": (
        lambda c: csv_bytes(
            c, order=("t", "px", "py", "yaw", "vx", "vy", "wz", "cmd_vx", "cmd_vy", "cmd_wz", "px")
        ),
        "log.csv",
        "px",
        ("'px'", "more than once"),
    ),
    "non-numeric": (
        lambda c: _csv_cell(c, "wz", 5, "fast"),
        "log.csv",
        "wz",
        ("'wz'", "row 5", "fast"),
    ),
    "empty cell": (lambda c: _csv_cell(c, "cmd_vy", 9, ""), "log.csv", "cmd_vy", ("row 9",)),
    "nan": (lambda c: csv_bytes(_with(c, "vy", 10, np.nan)), "log.csv", "vy", ("NaN", "row 10")),
    "inf npz": (
        lambda c: npz_bytes(_with(c, "cmd_vx", 12, np.inf)),
        "log.npz",
        "cmd_vx",
        ("infinite", "'cmd_vx'", "row 12"),
    ),
    "one sample": (
        lambda c: csv_bytes({k: v[:1] for k, v in c.items()}),
        "log.csv",
        "file",
        ("at least 2",),
    ),
    "header only": (lambda c: csv_bytes({k: v[:0] for k, v in c.items()}), "x.csv", "file", ("0",)),
    "time not increasing": (
        lambda c: csv_bytes(_with(c, "t", 7, c["t"][5])),
        "log.csv",
        "t",
        ("not strictly increasing", "row 7"),
    ),
    "irregular rate": (
        lambda c: csv_bytes(_drop_row(c, 20)),
        "log.csv",
        "t",
        ("irregular", "row 20"),
    ),
    "phase outside": (
        lambda c: csv_bytes(_with(c, "phase", 33, 1.0)),
        "log.csv",
        "phase",
        ("phase", "row 33", "[0, 1)"),
    ),
    "object array npz": (_object_npz, "log.npz", "vx", ("'vx'", "object")),
    "length mismatch npz": (
        lambda c: npz_bytes({**c, "wz": c["wz"][:-1]}),
        "log.npz",
        "wz",
        ("'wz'",),
    ),
    "2d column npz": (
        lambda c: npz_bytes({**c, "px": np.stack([c["px"], c["px"]], axis=1)}),
        "log.npz",
        "px",
        ("one-dimensional",),
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_log_parse(case: str, cols: dict[str, np.ndarray]) -> None:
    make, filename, field, needles = BAD[case]
    with pytest.raises(LogFormatError) as info:
        parse_log(make(cols), filename, max_samples=MAX)
    assert info.value.field == field, info.value.message
    for needle in needles:
        assert needle in info.value.message


@pytest.mark.parametrize("case", list(BAD))
def test_bad_log_http_422_names_column_or_row(
    case: str, cols: dict[str, np.ndarray], client: TestClient
) -> None:
    make, filename, field, needles = BAD[case]
    r = client.post("/v1/logs", files={"file": (filename or "upload", make(cols))})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert detail["code"] == "invalid_log"
    assert detail["field"] == field
    for needle in needles:
        assert needle in detail["message"]
    assert client.get("/v1/logs").json()["items"] == []  # nothing stored


def test_ragged_data_row_names_row(cols: dict[str, np.ndarray]) -> None:
    lines = csv_bytes(cols).decode().splitlines()
    lines[4] += ",3.0"
    with pytest.raises(LogFormatError) as info:
        parse_log(("\n".join(lines)).encode(), "x.csv", max_samples=MAX)
    assert info.value.field == "row 4" and "row 4" in info.value.message


def test_too_many_samples(cols: dict[str, np.ndarray]) -> None:
    for data in (csv_bytes(cols), npz_bytes(cols)):
        with pytest.raises(LogFormatError, match="at most 50"):
            parse_log(data, None, max_samples=50)


def test_missing_file_field_is_422(client: TestClient) -> None:
    r = client.post("/v1/logs", files={"other": ("x.csv", b"t\n")})
    assert r.status_code == 422
    assert r.json()["detail"]["field"] == "file"


def test_upload_over_limit_is_413(tmp_path: Path, cols: dict[str, np.ndarray]) -> None:
    with TestClient(create_app(Settings(store=tmp_path, max_upload_bytes=4096))) as c:
        r = c.post("/v1/logs", files={"file": ("log.csv", csv_bytes(cols))})
        assert r.status_code == 413
        assert r.json()["detail"]["code"] == "payload_too_large"
        assert c.get("/v1/logs").json()["items"] == []


def test_semicolon_csv_is_named(cols: dict[str, np.ndarray]) -> None:
    data = csv_bytes(cols).replace(b",", b";")
    with pytest.raises(LogFormatError, match="comma-separated"):
        parse_log(data, "x.csv", max_samples=MAX)
