"""Fixtures shared by the HTTP tests: one real uvicorn server (module scope) and a client."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest

from tests.helpers import running_server


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """Base URL of ``python -m service`` on 127.0.0.1 with a fresh store, auth off."""
    with running_server(tmp_path_factory.mktemp("store")) as base:
        yield base


@pytest.fixture(scope="module")
def client(server: str) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server, timeout=30) as c:
        yield c
