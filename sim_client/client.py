"""A small typed HTTP client of the koopnav fit service (``docs/service.md``, ``openapi/``).

``sim_client`` talks to the service only through this module, over HTTP: it never imports
``service``, so the simulator side runs against any deployed service of the same contract.

Errors: every non-2xx answer of the service has the body
``{"detail": {"code", "message", "field"}}``; it becomes a :class:`ServiceError` carrying those
three and the HTTP status, with the service's message as the exception text (so a bad log says
which column or row). Transport failures (connection refused, timeouts) become a
:class:`ServiceUnavailable`. Nothing from httpx leaks past this module.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import httpx

from sim_client.errors import SimClientError

LOG_SUFFIXES: tuple[str, ...] = (".csv", ".npz")


class ServiceError(SimClientError):
    """The service answered with an error (4xx/5xx) or a job it ran failed.

    Attributes:
        status: HTTP status (``None`` for a failed job).
        code: the service's error code (``invalid_log``, ``not_found``, ``fit_failed``...).
        field: what to fix as the service names it (a JSON path, a CSV column), or ``None``.
    """

    def __init__(
        self, message: str, status: int | None = None, code: str | None = None,
        field: str | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.status = status
        self.code = code
        self.field = field


class ServiceUnavailable(SimClientError):
    """The service could not be reached, or did not answer / finish in time."""


def _error_from(resp: httpx.Response) -> ServiceError:
    """Map an error response to a :class:`ServiceError`, tolerating non-JSON bodies."""
    try:
        detail = resp.json().get("detail")
    except ValueError:
        detail = None
    if isinstance(detail, dict) and "message" in detail:
        return ServiceError(
            str(detail["message"]), resp.status_code, detail.get("code"), detail.get("field")
        )
    text = resp.text.strip()[:300] or resp.reason_phrase
    return ServiceError(f"HTTP {resp.status_code}: {text}", resp.status_code)


def find_logs(directory: str | os.PathLike[str]) -> list[Path]:
    """Every ``*.csv`` / ``*.npz`` directly in ``directory``, sorted by name."""
    d = Path(directory)
    if not d.is_dir():
        raise SimClientError(f"log directory {d} does not exist")
    files = sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in LOG_SUFFIXES)
    if not files:
        raise SimClientError(f"no .csv or .npz logs in {d}")
    return files


class ServiceClient:
    """Client of one koopnav service, e.g. ``ServiceClient("http://127.0.0.1:8000")``.

    Usable as a context manager (closes the connection pool). ``timeout`` bounds every single
    request; waiting for a job is bounded separately by :meth:`wait`'s ``timeout``.

    ``token``: sent as ``Authorization: Bearer`` for a service started with ``KOOPNAV_TOKEN``
    (optional auth); default the first comma-separated entry of ``$KOOPNAV_TOKEN``, if set.
    """

    def __init__(self, base_url: str, timeout: float = 60.0, token: str | None = None) -> None:
        self.base_url = base_url.rstrip("/")
        if token is None:
            token = (os.environ.get("KOOPNAV_TOKEN") or "").split(",")[0].strip() or None
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=self.base_url, timeout=timeout, headers=headers)

    def __enter__(self) -> ServiceClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    # --- transport ------------------------------------------------------------------------

    def _request(self, method: str, path: str, *, retries: int = 5,
                 timeout: float | None = None, **kw: Any) -> Any:
        """One request; JSON body of a 2xx answer, :class:`ServiceError` otherwise.

        429 (too many jobs in flight) is retried after ``Retry-After`` (capped) up to
        ``retries`` times, as the service asks; everything else is reported at once.
        ``timeout`` (s) bounds this request instead of the client's default.
        """
        if timeout is not None:
            kw["timeout"] = timeout
        for attempt in range(retries + 1):
            try:
                resp = self._http.request(method, path, **kw)
            except httpx.TimeoutException as exc:
                after = f" after {timeout:.2f} s" if timeout is not None else ""
                raise ServiceUnavailable(
                    f"{method} {self.base_url}{path} timed out{after}"
                ) from exc
            except httpx.HTTPError as exc:
                raise ServiceUnavailable(
                    f"cannot reach the service at {self.base_url}: {exc}"
                ) from exc
            if resp.status_code == 429 and attempt < retries:
                time.sleep(min(float(resp.headers.get("retry-after", "1") or 1), 10.0))
                continue
            if resp.is_success:
                return resp.json() if resp.content else None
            raise _error_from(resp)
        raise AssertionError("unreachable")

    # --- endpoints --------------------------------------------------------------------------

    def health(self) -> dict[str, Any]:
        """``GET /healthz``."""
        return self._request("GET", "/healthz")

    def upload_log(self, path: str | os.PathLike[str]) -> dict[str, Any]:
        """``POST /v1/logs`` with one CSV/NPZ file; returns the stored log (id, samples...)."""
        p = Path(path)
        ctype = "text/csv" if p.suffix.lower() == ".csv" else "application/octet-stream"
        with p.open("rb") as fh:
            return self._request("POST", "/v1/logs", files={"file": (p.name, fh, ctype)})

    def upload_logs(
        self, paths: Iterable[str | os.PathLike[str]], progress: bool = False
    ) -> list[str]:
        """Upload each file in turn (one request each keeps every body far below the size cap);
        returns the log ids in the same order. A bad file raises naming the file."""
        from tqdm import tqdm

        paths = list(paths)
        ids = []
        for p in tqdm(paths, desc="upload", unit="log", disable=not progress):
            try:
                ids.append(self.upload_log(p)["id"])
            except ServiceError as exc:
                raise ServiceError(
                    f"{Path(p).name}: {exc.message}", exc.status, exc.code, exc.field
                ) from exc
        return ids

    def start_fit(self, body: dict[str, Any]) -> str:
        """``POST /v1/fits`` (body as the FitBody schema); returns the job id."""
        return self._request("POST", "/v1/fits", json=body)["job_id"]

    def start_sweep(self, body: dict[str, Any]) -> str:
        """``POST /v1/sweeps`` (same body; ``model`` is the base of the grid); the job id."""
        return self._request("POST", "/v1/sweeps", json=body)["job_id"]

    def job(self, job_id: str) -> dict[str, Any]:
        """``GET /v1/jobs/{id}``."""
        return self._request("GET", f"/v1/jobs/{job_id}")

    def wait(
        self,
        job_id: str,
        timeout: float = 3600.0,
        poll: float = 1.0,
        progress: bool = True,
        on_update: Callable[[dict[str, Any]], None] | None = None,
    ) -> dict[str, Any]:
        """Poll a job until it succeeds; show its progress and message in a tqdm bar.

        Raises :class:`ServiceError` (code ``job_failed``) with the job's error when it fails,
        and :class:`ServiceUnavailable` when it has not finished after ``timeout`` seconds.
        """
        from tqdm import tqdm

        deadline = time.monotonic() + timeout
        bar = tqdm(total=100, desc=job_id, unit="%", disable=not progress,
                   bar_format="{desc} {percentage:3.0f}%|{bar}| {elapsed} {postfix}")
        try:
            while True:
                j = self.job(job_id)
                bar.n = round(100 * float(j.get("progress") or 0.0), 1)
                bar.set_postfix_str((j.get("message") or j["status"])[:60], refresh=True)
                if on_update:
                    on_update(j)
                if j["status"] == "succeeded":
                    return j
                if j["status"] == "failed":
                    raise ServiceError(
                        f"job {job_id} failed: {j.get('error') or j.get('message')}",
                        code="job_failed",
                    )
                if time.monotonic() > deadline:
                    raise ServiceUnavailable(
                        f"job {job_id} not finished after {timeout:.0f} s "
                        f"(status {j['status']}, progress {j.get('progress')})"
                    )
                time.sleep(poll)
        finally:
            bar.close()

    def model(self, model_id: str) -> dict[str, Any]:
        """``GET /v1/models/{id}`` (metrics, spec, lift_dim, A/B where the kind has them)."""
        return self._request("GET", f"/v1/models/{model_id}")

    def predict(
        self,
        model_id: str,
        state: dict[str, float | None],
        commands: Sequence[Sequence[float]],
    ) -> list[dict[str, float | None]]:
        """``POST /v1/models/{id}/predict``: H + 1 world-frame states for H body commands."""
        body = {"state": state, "commands": [list(map(float, c)) for c in commands]}
        return self._request("POST", f"/v1/models/{model_id}/predict", json=body)["states"]

    # --- MPC sessions (the closed loop, docs/navigation.md) ---------------------------------
    # No 429 retries here: the loop has a deadline per request and its own backoff.

    def create_session(self, body: dict[str, Any], timeout: float = 10.0) -> str:
        """``POST /v1/sessions`` (body as docs/planning.md); returns the session id."""
        return str(self._request("POST", "/v1/sessions", retries=0, timeout=timeout,
                                 json=body)["id"])

    def step(self, session_id: str, state: dict[str, float | None],
             timeout: float) -> dict[str, Any]:
        """``POST /v1/sessions/{id}/step`` with the robot's state, within ``timeout`` seconds."""
        answer: dict[str, Any] = self._request(
            "POST", f"/v1/sessions/{session_id}/step", retries=0, timeout=timeout,
            json={"state": state})
        return answer

    def delete_session(self, session_id: str, timeout: float = 1.0) -> None:
        """``DELETE /v1/sessions/{id}``, best effort: an idle session expires on the server
        anyway, so a failure here is not reported."""
        with contextlib.suppress(SimClientError):
            self._request("DELETE", f"/v1/sessions/{session_id}", retries=0, timeout=timeout)
