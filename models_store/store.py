"""The store: ``<root>/{logs,models,jobs}`` (layout in docs/design.md).

Commit protocol: every file is written to a temp file in its final directory, fsynced and
``os.replace``d into place (atomic on POSIX), then the directory is fsynced. For logs and models
the JSON sidecar holding the payload checksums is written *last*: an object exists iff its
sidecar exists and every payload matches the checksum recorded there. A crash mid-write thus
leaves at most an orphan payload (removed by :meth:`Store.cleanup`), never a half object.

The store knows nothing of the service: it takes and returns plain data (dicts of numpy arrays,
JSON-able dicts, bytes) and raises only :mod:`models_store.errors`.

Models keep their (possibly large) ``A`` and ``B`` matrices in ``<id>.matrices.json`` so that the
sidecar, read by listings, stays small.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import io
import json
import math
import os
import re
import secrets
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from models_store.errors import CorruptObject, ObjectNotFound, StoreFull, StoreLocked

Arrays = dict[str, NDArray[Any]]

ID_RE = re.compile(r"^(log|mdl|job)_[0-9a-f]{12}$")
_PREFIX = {"logs": "log", "models": "mdl", "jobs": "job"}
_NOUN = {"logs": "log", "models": "model", "jobs": "job"}
#: model matrices kept out of the sidecar (see module docstring)
MATRIX_KEYS: tuple[str, ...] = ("A", "B")

# The job lifecycle, in one place (the HTTP process, the workers and a later distributed queue
# all go through :meth:`Store.update_job`, which refuses any other transition):
#
#   queued --> running --> succeeded
#     |   ^       |------> failed      (the fit raised, the worker died, the time limit passed)
#     |   |       |------> cancelled   (DELETE /v1/jobs/{id}: the worker is killed)
#     |   '-------'                    (a distributed queue retries a job whose worker died)
#     |------> failed                  (interrupted by a restart, no worker could start)
#     '------> cancelled
#
# A retried job starts a new ``attempt`` (the counter is the record's; every write of a worker
# names the attempt it belongs to through ``expect``, so the writes of an attempt that was
# given up on are refused, see :meth:`Store.update_job`).
JOB_STATUSES: tuple[str, ...] = ("queued", "running", "succeeded", "failed", "cancelled")
ACTIVE_STATUSES = frozenset({"queued", "running"})
TERMINAL_STATUSES = frozenset({"succeeded", "failed", "cancelled"})
JOB_TRANSITIONS: dict[str, frozenset[str]] = {
    "queued": frozenset({"running", "failed", "cancelled"}),
    "running": frozenset({"succeeded", "failed", "cancelled", "queued"}),
}
#: free space held back as a file (``<root>/.reserve``) and released when a job record cannot
#: be written for lack of space, so a job can still be marked failed on a full disk
RESERVE_BYTES = 1024 * 1024
_DISK_FULL = frozenset({errno.ENOSPC, errno.EDQUOT})


def new_id(prefix: str) -> str:
    """A fresh random id like ``mdl_0123456789ab`` (48 random bits)."""
    return f"{prefix}_{secrets.token_hex(6)}"


def validate_id(kind: str, item_id: object) -> str:
    """Return ``item_id`` if it is a well-formed id of ``kind``; else raise ObjectNotFound.

    Runs before any path is built, so ``../x`` and friends never reach the filesystem.
    """
    noun = _NOUN[kind]
    if (
        not isinstance(item_id, str)
        or not ID_RE.match(item_id)
        or not item_id.startswith(_PREFIX[kind] + "_")
    ):
        raise ObjectNotFound(f"no {noun} with id {str(item_id)[:80]!r}")
    return item_id


def now_iso() -> str:
    """UTC timestamp with microseconds; fixed width, so it sorts as a string."""
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays, tuples and non-finite floats into strict JSON values.

    NaN/inf become ``None``: strict JSON has no NaN, and the HTTP layer refuses to emit it.
    """
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, complex):
        return [jsonable(obj.real), jsonable(obj.imag)]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _missing(kind: str, item_id: str, name: str) -> CorruptObject:
    return CorruptObject(f"{_NOUN[kind]} {item_id} is corrupt: {name} is missing")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def disk_full(path: Path) -> StoreFull:
    """The error for a write under ``path`` that found no space."""
    return StoreFull(
        f"the store's disk is full (no space left writing {path.parent.name}/{path.name}); "
        "nothing was stored: free space on the store's disk and retry"
    )


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one.

    Raises :class:`StoreFull` (and leaves nothing behind) when the disk has no space.
    """
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        if exc.errno in _DISK_FULL:
            raise disk_full(path) from None
        raise
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.errno in _DISK_FULL:
            raise disk_full(path) from None
        raise
    _fsync_dir(path.parent)


def _dumps(obj: Any) -> bytes:
    return json.dumps(jsonable(obj), allow_nan=False, sort_keys=True).encode("utf-8")


def _loads(data: bytes) -> dict[str, Any]:
    """Read back a JSON object that :func:`_dumps` wrote (a dict by construction)."""
    record: dict[str, Any] = json.loads(data)
    return record


def _npz_bytes(arrays: Arrays) -> bytes:
    buf = io.BytesIO()
    clean: Arrays = {}
    for k, v in arrays.items():
        arr = np.asarray(v)
        if arr.dtype.kind == "O":
            # np.load(allow_pickle=False) could never read it back; refuse before writing.
            raise TypeError(f"array {k!r} has dtype object; only plain arrays can be stored")
        clean[k] = arr
    np.savez(buf, **clean)  # type: ignore[arg-type]  # numpy's stub: a **dict also matches savez's allow_pickle: bool
    return buf.getvalue()


@dataclass
class Listing:
    """Result of a listing: the readable items (sorted by created_at) and the corrupt ones."""

    items: list[dict[str, Any]] = field(default_factory=list)
    corrupt: list[dict[str, str]] = field(default_factory=list)


class Store:
    """Logs, models and jobs under one root directory; safe to share between processes."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        for sub in _PREFIX:
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        # payload path -> (mtime_ns, size) already verified, so listings do not rehash
        self._verified: dict[Path, tuple[int, int]] = {}
        self._lock = threading.Lock()
        self._owner_fd: int | None = None

    # ------------------------------------------------------------------ ownership

    def acquire_owner(self, *, shared: bool = False) -> None:
        """Take the store's owner lock (``<root>/.owner``), or raise StoreLocked.

        Exclusive by default: one single-machine server owns a store, because it recovers
        interrupted jobs at start-up, which would fail a live job of another server. With
        ``shared`` (the replicas and queue workers of a cluster, docs/scaling.md) the lock is a
        shared one: any number of cluster processes hold it together, and an exclusive owner
        cannot start while one of them does (nor they while it runs). The lock is an ``flock``
        on an open file, so the kernel drops it when the holder dies, however it dies; spawned
        workers do not inherit it. (On NFS, Linux emulates ``flock`` with byte-range locks,
        which the server arbitrates between machines.)
        """
        path = self.root / ".owner"
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            if shared:
                raise StoreLocked(
                    f"the store {self.root} is owned by a single-machine koopnav server (pid "
                    f"{holder}); stop it before starting cluster replicas or workers on it"
                ) from None
            raise StoreLocked(
                f"the store {self.root} is in use by another koopnav server (pid {holder}); "
                "stop that server or give this one another --store"
            ) from None
        if not shared:  # the pid of a shared holder would be one of many: none is written
            os.ftruncate(fd, 0)
            os.pwrite(fd, str(os.getpid()).encode(), 0)
        self._owner_fd = fd

    def release_owner(self) -> None:
        fd, self._owner_fd = self._owner_fd, None
        if fd is not None:
            os.close(fd)  # closing the descriptor drops the flock

    # ------------------------------------------------------------------ space

    def ensure_reserve(self) -> bool:
        """Hold :data:`RESERVE_BYTES` of disk in ``<root>/.reserve``; False if there is no room
        for it (the disk is full: the caller should refuse new work with 507)."""
        path = self.root / ".reserve"
        with contextlib.suppress(OSError):
            if path.stat().st_size >= RESERVE_BYTES:
                return True
        try:
            write_atomic(path, bytes(RESERVE_BYTES))
        except StoreFull:
            return False
        return True

    def _release_reserve(self) -> bool:
        try:
            (self.root / ".reserve").unlink()
        except FileNotFoundError:
            return False
        return True

    # ------------------------------------------------------------------ generic objects

    def _paths(self, kind: str, item_id: str) -> tuple[Path, Path]:
        d = self.root / kind
        return d / f"{item_id}.json", d / f"{item_id}.npz"

    def _read_sidecar(self, kind: str, item_id: str) -> dict[str, Any]:
        validate_id(kind, item_id)
        meta_path, _ = self._paths(kind, item_id)
        try:
            raw = meta_path.read_bytes()
        except FileNotFoundError:
            raise ObjectNotFound(f"no {_NOUN[kind]} with id {item_id!r}") from None
        try:
            meta = json.loads(raw)
            if not isinstance(meta, dict) or meta.get("id") != item_id:
                raise ValueError("sidecar does not describe this id")
        except ValueError as exc:
            raise CorruptObject(
                f"{_NOUN[kind]} {item_id} is corrupt: unreadable metadata ({exc})"
            ) from None
        return meta

    def _read_payload(self, kind: str, item_id: str, name: str, expected: str | None) -> bytes:
        """Read one payload file and check it against the checksum in the sidecar."""
        path = self.root / kind / name
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise _missing(kind, item_id, name) from None
        if expected is None or _sha256(data) != expected:
            raise CorruptObject(
                f"{_NOUN[kind]} {item_id} is corrupt: checksum mismatch in {name}"
            )
        st = path.stat()
        with self._lock:
            self._verified[path] = (st.st_mtime_ns, st.st_size)
        return data

    def _verify_payload(self, kind: str, item_id: str, name: str, expected: str | None) -> None:
        path = self.root / kind / name
        try:
            st = path.stat()
        except FileNotFoundError:
            raise _missing(kind, item_id, name) from None
        with self._lock:
            if self._verified.get(path) == (st.st_mtime_ns, st.st_size):
                return
        self._read_payload(kind, item_id, name, expected)

    def _payloads(self, kind: str, item_id: str, meta: dict[str, Any]) -> dict[str, str | None]:
        checks = meta.get("checksums")
        if not isinstance(checks, dict) or not checks:
            raise CorruptObject(f"{_NOUN[kind]} {item_id} is corrupt: no checksums")
        return {str(k): v for k, v in checks.items()}

    def _get_meta(self, kind: str, item_id: str, *, verify: bool = True) -> dict[str, Any]:
        meta = self._read_sidecar(kind, item_id)
        if verify:
            try:
                for name, digest in self._payloads(kind, item_id, meta).items():
                    self._verify_payload(kind, item_id, name, digest)
            except CorruptObject:
                self._deleted_meanwhile(kind, item_id)
                raise
        return meta

    def _deleted_meanwhile(self, kind: str, item_id: str) -> None:
        """Raise ObjectNotFound if the object's sidecar is gone now.

        A delete (in another thread, process or replica) removes the sidecar first and the
        payloads after it; a reader that got the sidecar just before sees missing payloads.
        That object was deleted, not corrupted: 404, not 500 (and not listed as corrupt).
        """
        if not self._paths(kind, item_id)[0].exists():
            raise ObjectNotFound(f"no {_NOUN[kind]} with id {item_id!r}") from None

    def _put(
        self, kind: str, item_id: str, payloads: dict[str, bytes], meta: dict[str, Any]
    ) -> dict[str, Any]:
        meta = dict(meta)
        meta["id"] = item_id
        meta.setdefault("created_at", now_iso())
        meta["checksums"] = {name: _sha256(data) for name, data in payloads.items()}
        # design.md names the sha256 of the npz; "checksums" covers every payload file
        meta["sha256"] = meta["checksums"].get(f"{item_id}.npz")
        meta_bytes = _dumps(meta)  # serialise first: a bad meta must not leave payloads behind
        d = self.root / kind
        written: list[Path] = []
        try:
            for name, data in payloads.items():
                write_atomic(d / name, data)
                written.append(d / name)
            write_atomic(d / f"{item_id}.json", meta_bytes)  # the commit marker, last
        except BaseException:
            for path in written:  # e.g. the disk filled up: no orphan payloads left behind
                with contextlib.suppress(OSError):
                    path.unlink()
            raise
        return _loads(meta_bytes)

    def _delete(self, kind: str, item_id: str) -> None:
        meta_path, _ = self._paths(kind, validate_id(kind, item_id))
        try:
            meta = json.loads(meta_path.read_bytes())
            names = list((meta.get("checksums") or {}).keys())
        except FileNotFoundError:
            raise ObjectNotFound(f"no {_NOUN[kind]} with id {item_id!r}") from None
        except ValueError:
            names = []
        # Sidecar first: the object disappears atomically, payloads are then just orphans.
        try:
            meta_path.unlink()
        except FileNotFoundError:  # a concurrent delete (another replica) got there first
            raise ObjectNotFound(f"no {_NOUN[kind]} with id {item_id!r}") from None
        _fsync_dir(meta_path.parent)
        for name in {*names, f"{item_id}.npz", f"{item_id}.matrices.json"}:
            if "/" in name or not name.startswith(item_id):
                continue  # never follow a path from a tampered sidecar
            with contextlib.suppress(FileNotFoundError):
                (self.root / kind / name).unlink()

    def _npz_payload(self, kind: str, item_id: str) -> bytes:
        """The checked bytes of ``<id>.npz``."""
        meta = self._read_sidecar(kind, item_id)
        name = f"{item_id}.npz"
        checks = self._payloads(kind, item_id, meta)
        try:
            return self._read_payload(kind, item_id, name, checks.get(name))
        except CorruptObject:
            self._deleted_meanwhile(kind, item_id)
            raise

    def _load_arrays(self, kind: str, item_id: str) -> Arrays:
        data = self._npz_payload(kind, item_id)
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                return {k: npz[k] for k in npz.files}
        except Exception:
            raise CorruptObject(
                f"{_NOUN[kind]} {item_id} is corrupt: undecodable arrays"
            ) from None

    def _list(self, kind: str, *, verify: bool = True) -> Listing:
        out = Listing()
        for path in (self.root / kind).glob("*.json"):
            item_id = path.name[: -len(".json")]
            if not ID_RE.match(item_id):
                continue  # e.g. <id>.matrices.json
            try:
                out.items.append(self._get_meta(kind, item_id, verify=verify))
            except ObjectNotFound:
                continue  # deleted while listing
            except CorruptObject as exc:
                out.corrupt.append({"id": item_id, "error": exc.message})
        out.items.sort(key=lambda m: (str(m.get("created_at", "")), m["id"]))
        out.corrupt.sort(key=lambda c: c["id"])
        return out

    def cleanup(self, min_age_s: float = 0.0) -> int:
        """Remove temp files and payloads left without a sidecar by an interrupted write.

        With ``min_age_s == 0``, call only when no other process is writing (a single-machine
        server at start-up). A shared store (cluster replicas) passes an age no write can take
        (an hour): younger files may be another replica's write in progress. Returns the count.
        """
        removed = 0
        cutoff = time.time() - min_age_s
        for kind in _PREFIX:
            d = self.root / kind
            for p in d.iterdir():
                if not p.is_file() or p.name == ".lock":
                    continue
                item_id, _, rest = p.name.partition(".")
                if rest == "json" and ID_RE.match(item_id):
                    continue  # a sidecar (or job record): committed by definition
                if p.name.endswith(".tmp") or not (d / f"{item_id}.json").exists():
                    with contextlib.suppress(FileNotFoundError):
                        if min_age_s and p.stat().st_mtime > cutoff:
                            continue
                        p.unlink()
                        removed += 1
        return removed

    # ------------------------------------------------------------------ logs

    def put_log(self, columns: Arrays, meta: dict[str, Any]) -> dict[str, Any]:
        """Store a log's column arrays as NPZ with ``meta`` as its sidecar; returns the sidecar
        (with the new id, ``created_at`` and the checksums)."""
        item_id = new_id("log")
        return self._put("logs", item_id, {f"{item_id}.npz": _npz_bytes(columns)}, meta)

    def get_log_meta(self, log_id: str) -> dict[str, Any]:
        return self._get_meta("logs", log_id)

    def load_log_arrays(self, log_id: str) -> Arrays:
        """The verified column arrays of a log (as given to :meth:`put_log`)."""
        return self._load_arrays("logs", log_id)

    def list_logs(self) -> Listing:
        return self._list("logs")

    def delete_log(self, log_id: str) -> None:
        self._delete("logs", log_id)

    # ------------------------------------------------------------------ models

    def put_model(self, arrays: Arrays, meta: dict[str, Any]) -> dict[str, Any]:
        """Store an immutable model: ``arrays`` as NPZ, ``meta`` as its sidecar.

        ``meta["A"]`` and ``meta["B"]`` (if present) go to ``<id>.matrices.json``; the returned
        metadata (the sidecar) does not contain them; see :meth:`load_model_matrices`.
        """
        item_id = new_id("mdl")
        meta = dict(meta)
        matrices = {k: meta.pop(k, None) for k in MATRIX_KEYS}
        payloads = {
            f"{item_id}.npz": _npz_bytes(arrays),
            f"{item_id}.matrices.json": _dumps(matrices),
        }
        return self._put("models", item_id, payloads, meta)

    def get_model_meta(self, model_id: str) -> dict[str, Any]:
        return self._get_meta("models", model_id)

    def load_model_arrays(self, model_id: str) -> Arrays:
        """The verified arrays of a model (as given to :meth:`put_model`)."""
        return self._load_arrays("models", model_id)

    def model_npz_bytes(self, model_id: str) -> bytes:
        """The verified NPZ file of a model, for download."""
        return self._npz_payload("models", model_id)

    def load_model_matrices(self, model_id: str) -> dict[str, Any]:
        """``{"A": [[...]] | None, "B": [[...]] | None}`` of a model."""
        meta = self._read_sidecar("models", model_id)
        name = f"{model_id}.matrices.json"
        checks = self._payloads("models", model_id, meta)
        if name not in checks:
            return dict.fromkeys(MATRIX_KEYS)
        try:
            data = self._read_payload("models", model_id, name, checks.get(name))
        except CorruptObject:
            self._deleted_meanwhile("models", model_id)
            raise
        matrices = json.loads(data)
        if not isinstance(matrices, dict):
            raise CorruptObject(f"model {model_id} is corrupt: {name} is not an object")
        return matrices

    def list_models(self) -> Listing:
        return self._list("models")

    def delete_model(self, model_id: str) -> None:
        self._delete("models", model_id)

    # ------------------------------------------------------------------ jobs

    @contextlib.contextmanager
    def _job_lock(self) -> Iterator[None]:
        """Serialise read-modify-write of job records across threads *and* processes."""
        with self._lock, open(self.root / "jobs" / ".lock", "a+b") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)

    def create_job(self, kind: str, request: dict[str, Any]) -> dict[str, Any]:
        """Persist a new queued job; returns its record."""
        now = now_iso()
        record: dict[str, Any] = {
            "id": new_id("job"),
            "kind": kind,
            "status": "queued",
            "progress": 0.0,
            "message": "queued",
            "model_id": None,
            "model_ids": None,
            "leaderboard": None,
            "error": None,
            "created_at": now,
            "updated_at": now,
            "request": request,
        }
        data = _dumps(record)
        write_atomic(self.root / "jobs" / f"{record['id']}.json", data)
        return _loads(data)

    def get_job(self, job_id: str) -> dict[str, Any]:
        validate_id("jobs", job_id)
        path = self.root / "jobs" / f"{job_id}.json"
        try:
            record = json.loads(path.read_bytes())
        except FileNotFoundError:
            raise ObjectNotFound(f"no job with id {job_id!r}") from None
        except ValueError:
            raise CorruptObject(f"job {job_id} is corrupt: unreadable record") from None
        if not isinstance(record, dict) or record.get("id") != job_id:
            raise CorruptObject(f"job {job_id} is corrupt: unreadable record")
        return record

    def update_job(self, job_id: str, *, force: bool = False,
                   expect: dict[str, Any] | None = None, **fields: Any) -> dict[str, Any]:
        """Merge ``fields`` into a job record atomically; returns the new record.

        A finished job (succeeded/failed/cancelled) is left unchanged unless ``force``: a late
        progress write from a worker must not resurrect a job already marked failed. A
        ``status`` that :data:`JOB_TRANSITIONS` does not allow from the current one leaves the
        record unchanged too (compare the returned status to see whether it applied), and so
        does a record whose fields differ from ``expect`` (compare-and-set, e.g.
        ``expect={"attempt": 2}``: only the attempt a worker runs may write).

        On a full disk the write is retried once after releasing the reserve (see
        :meth:`ensure_reserve`), so a job can always be marked failed.
        """
        with self._job_lock():
            record = self.get_job(job_id)
            current = record.get("status")
            if current in TERMINAL_STATUSES and not force:
                return record
            if expect and any(record.get(k) != v for k, v in expect.items()):
                return record
            new = fields.get("status", current)
            allowed = JOB_TRANSITIONS.get(str(current), frozenset())
            if new != current and not force and new not in allowed:
                return record
            record.update(fields)
            record["updated_at"] = now_iso()
            data = _dumps(record)
            path = self.root / "jobs" / f"{job_id}.json"
            try:
                write_atomic(path, data)
            except StoreFull:
                if not self._release_reserve():
                    raise
                write_atomic(path, data)
        return _loads(data)

    def delete_job(self, job_id: str) -> None:
        """Remove a job record (ObjectNotFound if there is none)."""
        validate_id("jobs", job_id)
        with self._job_lock():
            path = self.root / "jobs" / f"{job_id}.json"
            try:
                path.unlink()
            except FileNotFoundError:
                raise ObjectNotFound(f"no job with id {job_id!r}") from None
            _fsync_dir(path.parent)

    def list_jobs(self) -> Listing:
        out = Listing()
        for path in (self.root / "jobs").glob("*.json"):
            job_id = path.name[: -len(".json")]
            if not ID_RE.match(job_id):
                continue
            try:
                out.items.append(self.get_job(job_id))
            except ObjectNotFound:
                continue
            except CorruptObject as exc:
                out.corrupt.append({"id": job_id, "error": exc.message})
        out.items.sort(key=lambda m: (str(m.get("created_at", "")), m["id"]))
        return out
