"""Assets: directory resolution, sha256 check, and fetch from a local HTTP server.

The fetch test serves a copy of the assets laid out like upstream (unitree_rl_gym paths, the
upstream torso mesh name in g1_12dof.xml, the torso mesh under mjlab's path) from 127.0.0.1; it
links to the files in a tmp dir and never copies assets into the repo.
"""

from __future__ import annotations

import functools
import http.server
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from sim_client.cli import main
from sim_client.errors import AssetsError
from sim_client.g1 import assets


def _link_tree(src: Path, dst: Path) -> None:
    for e in assets.entries():
        (dst / e.path).parent.mkdir(parents=True, exist_ok=True)
        (dst / e.path).symlink_to(src / e.path)


def test_resolve_order(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv(assets.ENV_VAR, raising=False)
    assert assets.resolve_dir() == tmp_path / "xdg" / "koopnav" / "g1"
    monkeypatch.setenv(assets.ENV_VAR, str(tmp_path / "env"))
    assert assets.resolve_dir() == tmp_path / "env"
    assert assets.resolve_dir(tmp_path / "explicit") == tmp_path / "explicit"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.delenv(assets.ENV_VAR)
    assert assets.resolve_dir() == Path.home() / ".cache" / "koopnav" / "g1"


def test_manifest_lists_every_mesh_the_model_references() -> None:
    import re

    names = {e.path for e in assets.entries()}
    assert {"scene.xml", "g1_12dof.xml", "policy_motion.pt", "deploy_g1.yaml", "LICENSE"} <= names
    for e in assets.entries():
        if e.path == "g1_12dof.xml":
            # The patch rewrites exactly the torso mesh's file name (see the manifest note).
            old, new = 'file="torso_link_23dof_rev_1_0.STL"', 'file="torso_link_rev_1_0.STL"'
            assert e.patch == ((old, new),)
    assert all(re.fullmatch(r"[0-9a-f]{64}", e.sha256) for e in assets.entries())


@pytest.mark.sim
def test_check_accepts_the_real_assets(raw_assets_dir: Path) -> None:
    assert assets.check(raw_assets_dir) == raw_assets_dir
    xml = (raw_assets_dir / "g1_12dof.xml").read_text()
    import re

    meshes = {f"meshes/{m}" for m in re.findall(r'file="([^"]+\.STL)"', xml)}
    assert meshes == {e.path for e in assets.entries() if e.path.startswith("meshes/")}


@pytest.mark.sim
def test_check_names_corrupt_and_missing_files(
    raw_assets_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "g1"
    _link_tree(raw_assets_dir, d)
    bad = d / "meshes" / "pelvis.STL"
    data = bad.read_bytes()
    bad.unlink()
    bad.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))  # one flipped bit
    (d / "policy_motion.pt").unlink()
    with pytest.raises(AssetsError) as exc:
        assets.check(d)
    msg = str(exc.value)
    assert "corrupt (sha256 mismatch): meshes/pelvis.STL" in msg
    assert "missing: policy_motion.pt" in msg
    assert "koopnav-sim assets fetch" in msg and assets.ENV_VAR in msg
    assert main(["assets", "check", "--assets", str(d)]) == 2
    assert "meshes/pelvis.STL" in capsys.readouterr().err


def test_check_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(AssetsError, match=r"does not exist.*assets fetch"):
        assets.check(tmp_path / "nope")


def _upstream_layout(src: Path, root: Path) -> None:
    """Lay the assets out as the two upstream repositories hold them."""
    for e in assets.entries():
        prefix = "unitree" if e.source == "unitree_rl_gym" else "mjlab"
        dst = root / prefix / e.upstream_path
        dst.parent.mkdir(parents=True, exist_ok=True)
        if e.patch:
            data = (src / e.path).read_bytes()
            for old, new in e.patch:  # undo the local patch: upstream names the missing mesh
                data = data.replace(new.encode(), old.encode())
            dst.write_bytes(data)
        else:
            dst.symlink_to(src / e.path)


@pytest.fixture
def http_root(tmp_path: Path) -> Iterator[tuple[Path, str]]:
    root = tmp_path / "www"
    root.mkdir()
    handler = functools.partial(_QuietHandler, directory=str(root))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield root, f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:
        pass


@pytest.mark.sim
def test_fetch_from_local_server(
    raw_assets_dir: Path, tmp_path: Path, http_root: tuple[Path, str]
) -> None:
    root, url = http_root
    _upstream_layout(raw_assets_dir, root)
    dest = tmp_path / "cache" / "g1"
    rc = main(
        [
            "assets",
            "fetch",
            "--dest",
            str(dest),
            "--base-url",
            f"{url}/unitree/",
            "--base-url",
            f"mjlab={url}/mjlab/",
        ]
    )
    assert rc == 0
    assert assets.check(dest) == dest
    assert not list(dest.rglob("*.part"))  # atomic: no temp files left behind
    # A second fetch keeps verified files (no download needed even with the server gone).
    assets.fetch(dest, {"unitree_rl_gym": "http://127.0.0.1:9/", "mjlab": "http://127.0.0.1:9/"})


@pytest.mark.sim
def test_fetch_refuses_a_corrupt_download(
    raw_assets_dir: Path, tmp_path: Path, http_root: tuple[Path, str]
) -> None:
    root, url = http_root
    _upstream_layout(raw_assets_dir, root)
    served = root / "unitree" / "resources/robots/g1_description/scene.xml"
    text = served.read_text()
    served.unlink()
    served.write_text(text.replace("g1 scene", "g1 scene!"))
    (root / "mjlab").rename(root / "gone")
    dest = tmp_path / "dest"
    with pytest.raises(AssetsError) as exc:
        assets.fetch(dest, {"unitree_rl_gym": f"{url}/unitree", "mjlab": f"{url}/mjlab"})
    msg = str(exc.value)
    assert "scene.xml: checksum mismatch" in msg
    assert "meshes/torso_link_rev_1_0.STL: download" in msg and "mjlab" in msg
    assert not (dest / "scene.xml").exists()
    assert (dest / "policy_motion.pt").is_file()  # the good files were stored


def test_a_relative_assets_setting_is_made_absolute_once(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    from sim_client.g1.assets import ENV_VAR, absolute_env, resolve_dir

    (tmp_path / "g1").mkdir()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(ENV_VAR, "g1")
    assert resolve_dir() == tmp_path / "g1"
    assert resolve_dir("g1") == tmp_path / "g1"
    absolute_env()
    monkeypatch.chdir("/")  # what a later step or a worker started elsewhere sees
    assert resolve_dir() == tmp_path / "g1"
