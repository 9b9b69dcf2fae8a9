"""Start ../shared/tools/replay_vlm.py on a free port: for tests (via conftest) and benchmarks."""
from __future__ import annotations

import json
import re
import subprocess
import sys
import urllib.request
from dataclasses import dataclass
from pathlib import Path

SHARED = Path(__file__).resolve().parents[2] / "shared"
TOOL = SHARED / "tools" / "replay_vlm.py"
DATA = SHARED / "data" / "gvl_site"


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

    def stop(self) -> None:
        self.process.kill()
        self.process.wait()


def start_replay(*args: str) -> ReplayServer:
    """The replay server with extra command-line `args`; its port is read from its first line."""
    if not TOOL.exists():
        raise FileNotFoundError(f"{TOOL} is absent (../shared is not beside this clone)")
    process = subprocess.Popen(
        [sys.executable, str(TOOL), "--data", str(DATA), "--port", "0", *args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    line = process.stdout.readline()
    match = re.search(r"127\.0\.0\.1:(\d+)", line)
    if not match:
        process.kill()
        raise RuntimeError(f"replay server did not start: {line!r}")
    return ReplayServer(process, int(match.group(1)))
