"""Parse and validate one uploaded trajectory log (CSV or NPZ) into a :class:`Trajectory`.

Pure: bytes in, a validated ``Trajectory`` or a :class:`~service.errors.LogFormatError` out; no
file I/O. Every error names what to fix: the column (``field="vx"``) and, for per-sample
problems, the data row (``field="row 17"``, 1-based, not counting the CSV header; for NPZ the
1-based sample index).

Whether a log is long enough for one window depends on the fit's ``dt`` and ``window``, so that
check happens when a fit builds its dataset (``DatasetError`` from the core), not here.
"""

from __future__ import annotations

import contextlib
import csv
import io
import threading
import zipfile
from collections.abc import Iterator
from typing import Any, Protocol

import numpy as np

from models_store import Arrays
from service.arrays import FloatArray
from service.errors import CorruptData, LimitExceeded, LogFormatError
from service.koopman.trajectory import OPTIONAL_COLUMNS, REQUIRED_COLUMNS, Trajectory

#: a sample interval may differ from the median interval by this fraction before the rate is
#: called irregular. Dropped samples (100 % off) and real jitter are caught; timestamps written
#: with 3-4 decimals (up to ~2 % rounding at 30 Hz) are not rejected.
RATE_TOLERANCE = 0.05
#: accepted sample intervals (s): 10 kHz to one sample a minute. Outside it the rate is no
#: robot log (a step of 5e-324 s made the rate infinite, and a stored inf broke every listing)
MIN_DT, MAX_DT = 1e-4, 60.0
#: CSV lines parsed per ``numpy.loadtxt`` call; a bad row is then searched in one block only
CSV_BLOCK = 1 << 16
#: the block a bad row is bisected down to before Python looks at it cell by cell
CSV_SLOW_ROWS = 256
#: members an NPZ may hold (a log has at most 11 columns; extra members are ignored but counted)
MAX_NPZ_MEMBERS = 64

ZIP_MAGIC = b"PK\x03\x04"
_USED_COLUMNS: tuple[str, ...] = (*REQUIRED_COLUMNS, *OPTIONAL_COLUMNS)


def parse_log(data: bytes, filename: str | None, *, max_samples: int) -> Trajectory:
    """Decode ``data`` (CSV with a header row, or NPZ) and validate it as one trajectory.

    Args:
        data: the uploaded file's bytes.
        filename: the client's file name, used only to pick the format (``.npz``) and for
            messages; the content's zip magic also selects NPZ.
        max_samples: refuse logs with more samples than this.

    Raises:
        LogFormatError: with ``field`` naming the column or row at fault.
    """
    if not data:
        raise LogFormatError("the uploaded file is empty", field="file")
    is_npz = data[:4] == ZIP_MAGIC or (filename or "").lower().endswith(".npz")
    cols = _read_npz(data, max_samples) if is_npz else _read_csv(data, max_samples)
    return _validate(cols, max_samples)


# --------------------------------------------------------------------------- CSV


def _read_csv(data: bytes, max_samples: int) -> dict[str, FloatArray]:
    try:
        # utf-8-sig drops a leading byte-order mark (spreadsheet exports write one).
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise LogFormatError(
            "unreadable file: expected a UTF-8 CSV with a header row or an NPZ archive "
            f"(byte {exc.start} is not UTF-8)",
            field="file",
        ) from None
    if "\x00" in text:
        raise LogFormatError(
            "unreadable file: binary content; expected a CSV with a header row or an NPZ archive",
            field="file",
        )
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()  # trailing blank lines are harmless
    if not lines or not lines[0].strip():
        raise LogFormatError("the CSV has no header row", field="file")
    header = [h.strip() for h in next(csv.reader([lines[0]]))]
    if len(header) == 1 and any(sep in header[0] for sep in (";", "\t", "|")):
        raise LogFormatError(
            "the CSV must be comma-separated (the header row has no commas)", field="file"
        )
    body = lines[1:]
    if len(body) > max_samples:
        raise LogFormatError(
            f"the log has {len(body)} samples; at most {max_samples} are accepted", field="file"
        )
    index = _column_index(header)

    if not body:
        return {name: np.empty(0) for name in index}
    # C-speed parsing block by block (numpy.loadtxt); only a block that fails is searched for
    # its first bad row, by bisection, and only the last few hundred rows are looked at cell
    # by cell in Python to name the culprit. (Parsing all 2e6 rows in Python took 13 s.)
    blocks = [_csv_block(body, k, min(k + CSV_BLOCK, len(body)), header)
              for k in range(0, len(body), CSV_BLOCK)]
    table = np.vstack(blocks)
    return {name: table[:, i] for name, i in index.items()}


def _loadtxt(lines: list[str], n_fields: int) -> FloatArray | None:
    """The lines as an (n, n_fields) table, or None if any line is not n_fields numbers."""
    try:
        table = np.loadtxt(lines, delimiter=",", dtype=np.float64, ndmin=2, quotechar='"',
                           comments=None)
    except ValueError:
        return None
    return table if table.shape == (len(lines), n_fields) else None


def _csv_block(body: list[str], lo: int, hi: int, header: list[str]) -> FloatArray:
    """Rows ``lo:hi`` of the body parsed, or the LogFormatError of the first bad row."""
    table = _loadtxt(body[lo:hi], len(header))
    if table is not None:
        return table
    while hi - lo > CSV_SLOW_ROWS:  # bisect: the first half that fails holds the first bad row
        mid = (lo + hi) // 2
        if _loadtxt(body[lo:mid], len(header)) is None:
            hi = mid
        else:
            lo = mid
    _csv_slow(body[lo:hi], header, first_row=lo + 1)
    # loadtxt refused a block that Python reads fine (e.g. a quoted field): accept Python's
    return np.vstack([_csv_slow(body[k:k + CSV_SLOW_ROWS], header, first_row=k + 1)
                      for k in range(lo, hi, CSV_SLOW_ROWS)])


def _column_index(header: list[str]) -> dict[str, int]:
    """Map each used column to its position; name duplicated and missing columns."""
    seen: dict[str, int] = {}
    for i, name in enumerate(header):
        if name in seen and name in _USED_COLUMNS:
            raise LogFormatError(f"column {name!r} appears more than once", field=name)
        seen.setdefault(name, i)
    missing = [c for c in REQUIRED_COLUMNS if c not in seen]
    if missing:
        raise LogFormatError(
            f"missing column {missing[0]!r} (missing: {', '.join(missing)}); a log needs the "
            f"columns {', '.join(REQUIRED_COLUMNS)} and optionally phase",
            field=missing[0],
        )
    return {c: seen[c] for c in _USED_COLUMNS if c in seen}


def _csv_slow(body: list[str], header: list[str], first_row: int = 1) -> FloatArray:
    """Parse cell by cell (rows numbered from ``first_row``), naming the first bad cell."""
    out = np.empty((len(body), len(header)))
    for r, fields in enumerate(csv.reader(body)):
        row = r + first_row
        if not fields or all(not f.strip() for f in fields):
            raise LogFormatError(f"row {row} (line {row + 1}) is empty", field=f"row {row}")
        if len(fields) != len(header):
            raise LogFormatError(
                f"row {row} (line {row + 1}) has {len(fields)} values but the header has "
                f"{len(header)} columns",
                field=f"row {row}",
            )
        for c, cell in enumerate(fields):
            try:
                out[r, c] = float(cell)
            except ValueError:
                raise LogFormatError(
                    f"non-numeric value {cell.strip()[:40]!r} in column {header[c]!r} at "
                    f"row {row} (line {row + 1})",
                    field=header[c],
                ) from None
    return out


# --------------------------------------------------------------------------- NPZ


def _npz_members(data: bytes) -> tuple[zipfile.ZipFile, dict[str, zipfile.ZipInfo]]:
    """The archive and its members by column name (``t.npy`` and ``t`` both name ``t``, as
    ``numpy.load`` reads them: a guard that looked only for ``t.npy`` let ``t`` through)."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        infos = archive.infolist()
    except Exception:
        # zipfile raises many types (BadZipFile, ValueError, OSError, EOFError...); all of
        # them mean the same thing to the caller.
        raise LogFormatError(
            "unreadable NPZ archive (not a valid .npz written by numpy.savez)", field="file"
        ) from None
    if len(infos) > MAX_NPZ_MEMBERS:
        raise LogFormatError(f"the NPZ holds {len(infos)} members; a log has at most "
                             f"{len(_USED_COLUMNS)} columns", field="file")
    members: dict[str, zipfile.ZipInfo] = {}
    for info in infos:
        name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
        if name not in _USED_COLUMNS:
            continue  # never read
        if name in members:
            raise LogFormatError(f"column {name!r} appears more than once", field=name)
        members[name] = info
    return archive, members


def _npz_column(archive: zipfile.ZipFile, info: zipfile.ZipInfo, name: str,
                max_samples: int) -> FloatArray:
    """Column ``name`` as float64, refused unless a 1-D real array within the sample cap.

    Never trusts the archive: the declared uncompressed size is checked first, then the
    ``.npy`` header (dtype, shape) is read and checked *before* any array is allocated, and
    only the bytes that shape needs are decompressed (``numpy.load`` would allocate whatever
    the header claims and inflate whatever the member holds: a zip bomb).
    """
    if info.file_size > max_samples * 8 + 4096:
        raise LogFormatError(f"column {name!r} holds more than {max_samples} samples; at most "
                             f"{max_samples} are accepted", field="file")
    try:
        with archive.open(info) as f:
            version = np.lib.format.read_magic(f)
            read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                           else np.lib.format.read_array_header_2_0)
            shape, _fortran_order, dtype = read_header(f)
            if dtype.hasobject or dtype.kind not in "fiu" or dtype.itemsize > 8:
                raise LogFormatError(
                    f"column {name!r} has dtype {dtype}; expected a plain real number type "
                    "(object arrays are refused)", field=name)
            if len(shape) != 1:
                raise LogFormatError(
                    f"column {name!r} must be one-dimensional, got shape {list(shape)}",
                    field=name)
            if shape[0] > max_samples:
                raise LogFormatError(f"the log has {shape[0]} samples; at most {max_samples} "
                                     "are accepted", field="file")
            nbytes = int(shape[0]) * dtype.itemsize
            raw = f.read(nbytes)
            if len(raw) != nbytes or f.read(1):
                raise LogFormatError(f"column {name!r} is truncated or longer than its header "
                                     "says", field=name)
    except LogFormatError:
        raise
    except Exception:  # BadZipFile (CRC), zlib.error, ValueError (bad header), EOFError...
        raise LogFormatError(f"column {name!r} is not a readable numpy array", field=name
                             ) from None
    col: FloatArray = np.frombuffer(raw, dtype=dtype).astype(np.float64)
    return col


def _read_npz(data: bytes, max_samples: int) -> dict[str, FloatArray]:
    archive, members = _npz_members(data)
    with archive:
        missing = [c for c in REQUIRED_COLUMNS if c not in members]
        if missing:
            raise LogFormatError(
                f"missing column {missing[0]!r} (missing: {', '.join(missing)}); the NPZ needs "
                f"arrays named {', '.join(REQUIRED_COLUMNS)} and optionally phase",
                field=missing[0],
            )
        cols = {name: _npz_column(archive, members[name], name, max_samples)
                for name in _USED_COLUMNS if name in members}
    n = cols["t"].shape[0]
    for name, arr in cols.items():
        if arr.shape[0] != n:
            raise LogFormatError(
                f"column {name!r} has {arr.shape[0]} samples but 't' has {n}", field=name
            )
    return cols


# --------------------------------------------------------------------------- checks


def validate_columns(cols: dict[str, FloatArray], max_samples: int) -> Trajectory:
    """The checks every log passes, whatever its format (CSV, NPZ, ROS 2 bag): sample cap,
    finite values, strictly increasing time at a fixed rate, phase in [0, 1)."""
    return _validate(cols, max_samples)


def _validate(cols: dict[str, FloatArray], max_samples: int) -> Trajectory:
    n = cols["t"].shape[0]
    if n > max_samples:
        raise LogFormatError(
            f"the log has {n} samples; at most {max_samples} are accepted", field="file"
        )
    for name in _USED_COLUMNS:
        if name not in cols:
            continue
        bad = np.flatnonzero(~np.isfinite(cols[name]))
        if bad.size:
            row = int(bad[0]) + 1
            value = "NaN" if np.isnan(cols[name][bad[0]]) else "infinite value"
            raise LogFormatError(
                f"{value} in column {name!r} at row {row} ({bad.size} non-finite values)",
                field=name,
            )
    if n < 2:
        raise LogFormatError(f"the log has {n} samples; at least 2 are needed", field="file")

    t = cols["t"]
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        row = int(bad[0]) + 2
        raise LogFormatError(
            f"time is not strictly increasing at row {row} (t={t[row - 1]!r} after "
            f"t={t[row - 2]!r})",
            field="t",
        )
    median = float(np.median(dt))
    if not MIN_DT <= median <= MAX_DT:
        raise LogFormatError(
            f"the sample interval {median:.3g} s is outside [{MIN_DT:g}, {MAX_DT:g}] s "
            f"(a rate between {1 / MAX_DT:.3g} Hz and {1 / MIN_DT:g} Hz)", field="t")
    bad = np.flatnonzero(np.abs(dt - median) > RATE_TOLERANCE * median)
    if bad.size:
        row = int(bad[0]) + 2
        raise LogFormatError(
            f"irregular sample rate at row {row}: interval {dt[bad[0]]:.6g} s against the "
            f"median {median:.6g} s (a log must have a fixed rate; "
            f"tolerance {RATE_TOLERANCE:.0%})",
            field="t",
        )
    if "phase" in cols:
        ph = cols["phase"]
        bad = np.flatnonzero((ph < 0.0) | (ph >= 1.0))
        if bad.size:
            row = int(bad[0]) + 1
            raise LogFormatError(
                f"phase {ph[bad[0]]!r} at row {row} is outside [0, 1)", field="phase"
            )
    return Trajectory.from_arrays(cols)


def ingest_logs(
    store: LogSink, uploads: list[tuple[bytes, str | None]], *, max_samples: int,
    robot: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Parse every upload, then store them all: one bad file stores none of them.

    The error of a bad file names it (``file[1]`` when several were sent) so the caller knows
    which one to fix.
    """
    trajs = []
    for i, (data, filename) in enumerate(uploads):
        try:
            trajs.append(parse_log(data, filename, max_samples=max_samples))
        except LogFormatError as exc:
            if len(uploads) == 1:
                raise
            name = f" ({filename})" if filename else ""
            raise LogFormatError(
                f"file[{i}]{name}: {exc.message}", field=f"file[{i}].{exc.field}"
            ) from None
    stored: list[dict[str, Any]] = []
    try:
        for traj, (_, filename) in zip(trajs, uploads, strict=True):
            stored.append(store_log(store, traj, filename, robot))
    except BaseException:
        for meta in stored:  # a disk error midway must not leave half of the batch
            with contextlib.suppress(Exception):
                store.delete_log(meta["id"])
        raise
    return stored


class LogSink(Protocol):
    """What :func:`ingest_logs` needs from the store (``models_store.Store``)."""

    def put_log(self, columns: Arrays, meta: dict[str, Any]) -> dict[str, Any]: ...

    def delete_log(self, log_id: str) -> None: ...


class LogSource(Protocol):
    """What :func:`load_trajectory` needs from the store (``models_store.Store``)."""

    def load_log_arrays(self, log_id: str) -> Arrays: ...


def log_meta(traj: Trajectory, filename: str | None,
             robot: dict[str, Any] | None = None) -> dict[str, Any]:
    """The sidecar of a stored log (what ``GET /v1/logs/{id}`` shows, besides the id).

    ``robot``: the validated robot profile (``service.robot.RobotProfile.to_dict``) the log
    was recorded on; left out, the log describes the built-in g1.
    """
    meta: dict[str, Any] = {
        "samples": traj.samples,
        "rate_hz": traj.rate_hz,
        "duration_s": traj.duration_s,
        "has_phase": traj.has_phase,
        "filename": filename,
    }
    if robot is not None:
        meta["robot"] = robot
    return meta


def store_log(store: LogSink, traj: Trajectory, filename: str | None,
              robot: dict[str, Any] | None = None) -> dict[str, Any]:
    """Store a validated trajectory as its column arrays; returns its metadata (with the id)."""
    return store.put_log(traj.to_arrays(), log_meta(traj, filename, robot))


def load_trajectory(store: LogSource, log_id: str) -> Trajectory:
    """The stored log ``log_id`` as a :class:`Trajectory` (the store checks the checksum)."""
    columns = store.load_log_arrays(log_id)
    try:
        return Trajectory.from_arrays(columns)
    except (KeyError, ValueError, TypeError):
        raise CorruptData(f"log {log_id} is corrupt: undecodable arrays", field="id") from None


class ParseSlots:
    """At most ``n`` uploads parsed at once: each holds several times its size in memory while
    it is decoded, so concurrency, not only size, bounds the memory uploads can take. A request
    that finds no slot within ``wait_s`` gets LimitExceeded (429 with Retry-After)."""

    def __init__(self, n: int, wait_s: float) -> None:
        self._sem = threading.BoundedSemaphore(n)
        self.n = n
        self.wait_s = wait_s

    @contextlib.contextmanager
    def slot(self) -> Iterator[None]:
        if not self._sem.acquire(timeout=self.wait_s):
            raise LimitExceeded(
                f"{self.n} uploads are being parsed already (KOOPNAV_MAX_CONCURRENT_UPLOADS); "
                "retry shortly", field="file", retry_after=2,
            )
        try:
            yield
        finally:
            self._sem.release()
