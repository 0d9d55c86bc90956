"""Locating, verifying and downloading the G1 simulation assets.

The assets (MJCF, meshes, TorchScript policy, deploy config, license) are data, never committed.
Their sha256 list lives in the repo (``assets_manifest.json``). The directory is found by, in
order: an explicit ``--assets DIR``; the environment variable ``KOOPNAV_G1_ASSETS``; the user
cache ``$XDG_CACHE_HOME/koopnav/g1`` (``~/.cache/koopnav/g1`` when XDG_CACHE_HOME is unset).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import httpx

from sim_client.errors import AssetsError

ENV_VAR = "KOOPNAV_G1_ASSETS"
MANIFEST_PATH = Path(__file__).with_name("assets_manifest.json")
HOW_TO_GET = (
    "Get them with `koopnav-sim assets fetch` (downloads into the user cache and verifies "
    f"every checksum), or point {ENV_VAR} (or --assets) at a directory that holds them."
)


@dataclass(frozen=True)
class AssetEntry:
    """One file of the manifest.

    Attributes:
        path: path relative to the assets directory (the name the simulator uses).
        sha256: checksum of the file as the simulator uses it (after ``patch``).
        source: key into the manifest's ``sources`` (which repository it comes from).
        upstream_path: its path in that repository (may differ from ``path``).
        patch: ``(old, new)`` byte-string substitutions applied after download.
    """

    path: str
    sha256: str
    source: str
    upstream_path: str
    patch: tuple[tuple[str, str], ...] = ()


@cache
def load_manifest() -> dict[str, Any]:
    """The parsed ``assets_manifest.json``."""
    with MANIFEST_PATH.open(encoding="utf-8") as f:
        return json.load(f)


def entries() -> list[AssetEntry]:
    """Every file the simulation needs, in manifest order."""
    out = []
    for path, e in load_manifest()["files"].items():
        out.append(
            AssetEntry(
                path=path,
                sha256=e["sha256"],
                source=e["source"],
                upstream_path=e["upstream_path"],
                patch=tuple((old, new) for old, new in e.get("patch", ())),
            )
        )
    return out


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/koopnav/g1``, or ``~/.cache/koopnav/g1`` when XDG_CACHE_HOME is unset."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "koopnav" / "g1"


def resolve_dir(explicit: str | os.PathLike[str] | None = None) -> Path:
    """The assets directory: ``explicit`` > ``$KOOPNAV_G1_ASSETS`` > the user cache dir.

    Only resolves the setting, to an absolute path (a relative one means relative to the
    current directory now, not to wherever a later step runs); :func:`check` says whether the
    files are there.
    """
    if explicit:
        return Path(explicit).expanduser().resolve()
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env).expanduser().resolve()
    return default_cache_dir()


def absolute_env() -> None:
    """Make ``$KOOPNAV_G1_ASSETS`` absolute in this process's environment, once, at start-up:
    worker processes and subprocesses started later (from other directories) inherit it."""
    env = os.environ.get(ENV_VAR)
    if env:
        os.environ[ENV_VAR] = str(Path(env).expanduser().resolve())


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def problems(directory: Path) -> list[str]:
    """One line per missing or corrupt file under ``directory`` (empty when all is well)."""
    out = []
    for e in entries():
        p = directory / e.path
        if not p.is_file():
            out.append(f"missing: {e.path}")
        elif sha256_file(p) != e.sha256:
            out.append(f"corrupt (sha256 mismatch): {e.path}")
    return out


def check(directory: str | os.PathLike[str] | None = None) -> Path:
    """Verify every manifest file in the resolved assets directory; return the directory.

    Raises:
        AssetsError: naming every missing or corrupt file and how to get the assets.
    """
    d = resolve_dir(directory)
    if not d.is_dir():
        raise AssetsError(f"G1 assets directory {d} does not exist. {HOW_TO_GET}")
    bad = problems(d)
    if bad:
        lines = "\n  ".join(bad)
        raise AssetsError(
            f"G1 assets in {d} failed verification ({len(bad)} of {len(entries())} files):"
            f"\n  {lines}\n{HOW_TO_GET}"
        )
    return d


def _apply_patch(data: bytes, patch: tuple[tuple[str, str], ...]) -> bytes:
    for old, new in patch:
        data = data.replace(old.encode(), new.encode())
    return data


def _atomic_write(dest: Path, data: bytes) -> None:
    """Write via a temp file in the same directory and rename, so no half file is ever seen."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=f".{dest.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, dest)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def fetch(
    dest: str | os.PathLike[str] | None = None,
    base_urls: dict[str, str] | None = None,
    *,
    timeout_s: float = 60.0,
    force: bool = False,
    progress: Callable[[str], None] | None = None,
) -> Path:
    """Download every manifest file into ``dest`` (default: the resolved assets dir).

    Each file is fetched from ``base_urls[source] + upstream_path`` (defaults: the manifest's
    ``sources``; unitree_rl_gym pinned at commit 276801e), patched as the manifest says, checked
    against its sha256 and only then moved into place (temp file + rename). Files already
    present with the right checksum are kept unless ``force``.

    Raises:
        AssetsError: listing every file that could not be downloaded or failed its checksum.
    """
    d = resolve_dir(dest)
    sources = load_manifest()["sources"]
    urls = {k: v["base_url"] for k, v in sources.items()}
    urls.update(base_urls or {})
    failed: list[str] = []
    with httpx.Client(timeout=timeout_s, follow_redirects=True) as client:
        for e in entries():
            target = d / e.path
            if not force and target.is_file() and sha256_file(target) == e.sha256:
                continue
            url = urls[e.source].rstrip("/") + "/" + e.upstream_path
            if progress is not None:
                progress(e.path)
            try:
                r = client.get(url)
                r.raise_for_status()
            except httpx.HTTPError as exc:
                failed.append(f"{e.path}: download from {url} failed ({exc})")
                continue
            data = _apply_patch(r.content, e.patch)
            got = hashlib.sha256(data).hexdigest()
            if got != e.sha256:
                failed.append(f"{e.path}: checksum mismatch for {url} (got {got[:12]}…)")
                continue
            _atomic_write(target, data)
    if failed:
        lines = "\n  ".join(failed)
        raise AssetsError(
            f"fetching G1 assets into {d} failed for {len(failed)} file(s):\n  {lines}\n"
            "The torso mesh is not in unitree_rl_gym: it comes from the mjlab asset zoo "
            "(--base-url mjlab=URL to change where). "
            f"Or point {ENV_VAR} at a directory that already holds the assets."
        )
    return d
