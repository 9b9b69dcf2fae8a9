"""Shared fixtures: where ../shared is, and a replay VLM server started per test module.

Tests that need ../shared (real robot data, the replay server) use these fixtures and
are skipped on a fresh clone without it.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared"


def shared_path(*parts: str) -> Path:
    """A path under ../shared, skipping the calling test when it is absent."""
    path = SHARED.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"{path} is absent (../shared is not beside this clone)")
    return path


@dataclass
class ReplayServer:
    """A running `replay_vlm.py`; `base_url` ends in /v1 (OpenAI style), `root` has none."""

    process: subprocess.Popen
    port: int

    @property
    def root(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def base_url(self) -> str:
        return f"{self.root}/v1"

    def stats(self) -> dict:
        with urllib.request.urlopen(f"{self.root}/stats", timeout=10) as response:
            return json.load(response)


def start_replay(*args: str) -> ReplayServer:
    """Start the replay server on a free port with extra command-line `args`."""
    tool = shared_path("tools", "replay_vlm.py")
    data = shared_path("data", "gvl_site")
    process = subprocess.Popen(
        [sys.executable, str(tool), "--data", str(data), "--port", "0", *args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    line = process.stdout.readline()
    match = re.search(r"127\.0\.0\.1:(\d+)", line)
    if not match:
        process.kill()
        raise RuntimeError(f"replay server did not start: {line!r}")
    return ReplayServer(process, int(match.group(1)))


@pytest.fixture(scope="module")
def replay():
    """A fault-free replay server shared by one test module."""
    server = start_replay()
    yield server
    server.process.kill()
    server.process.wait()


@pytest.fixture
def replay_factory():
    """Start replay servers with custom options; all are stopped after the test."""
    servers: list[ReplayServer] = []

    def start(*args: str) -> ReplayServer:
        server = start_replay(*args)
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.process.kill()
        server.process.wait()


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    """Keep every test's response cache in its own folder, never the user's."""
    monkeypatch.setenv("GVL_CACHE_DIR", str(tmp_path / "gvl-cache"))
