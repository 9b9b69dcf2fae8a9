"""--dry-run: images, token estimates and cost for a run, with no request sent."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from gvl.backends.openai import OpenAIBackend
from gvl.cli import main
from gvl.dryrun import estimate
from gvl.estimators.gvl import GVL
from gvl.estimators.topreward import OPENAI_OPTIONS, TOPReward, prefix_ends
from gvl.pricing import PriceTable
from gvl.sources import load_trajectory
from gvl.types import Trajectory
from tests.openai_server import openai_server  # noqa: F401
from tests.wire_servers import gemini_server  # noqa: F401


def frames(n: int, size=(96, 64)) -> np.ndarray:
    return np.stack([np.full((size[1], size[0], 3), (7 * i) % 256, np.uint8) for i in range(n)])


class NoFrames:
    def __len__(self) -> int:
        return 0

    def read(self, indices):
        return []


def test_gvl_on_30_frames_counts_anchor_and_frames_and_sends_nothing(openai_server):
    backend = OpenAIBackend("gpt-4o", base_url=openai_server.base_url, api_key="sk-x")
    trajectory = load_trajectory(frames(60), "open the drawer", id="ep0")
    result = estimate(GVL(backend, num_frames=30, cache=False), [trajectory])
    assert openai_server.count == 0
    assert (result.trajectories, result.requests, result.images) == (1, 1, 31)  # anchor + 30 frames
    per_image = 170 + 85  # one 512-px tile each
    assert result.input_tokens > 31 * per_image
    assert result.output_tokens == 20 + 40 * 30
    price = PriceTable.load().lookup("gpt-4o")
    assert result.cost == pytest.approx((result.input_tokens * price.input + result.output_tokens * price.output) / 1e6)
    text = str(result)
    assert "images         31" in text and "nothing was sent" in text and "$" in text
    assert result.to_dict()["images"] == 31


def test_unknown_price_and_bad_episodes_are_reported_not_fatal(openai_server):
    backend = OpenAIBackend("my-local-vlm", base_url=openai_server.base_url)
    good = load_trajectory(frames(10), "pick up the cup", id="good")
    no_frames = Trajectory(id="empty", frames=NoFrames(), task="x")
    result = estimate(GVL(backend, num_frames=30, cache=False), [good, no_frames])
    assert result.cost is None and "unknown" in str(result)
    assert result.trajectories == 2 and result.requests == 1 and len(result.skipped) == 1
    assert openai_server.count == 0


def test_topreward_counts_one_prompt_per_prefix_and_one_answer_token(openai_server):
    backend = OpenAIBackend("qwen3-vl", base_url=openai_server.base_url, **OPENAI_OPTIONS)
    trajectory = load_trajectory(frames(30), "open the drawer", id="ep0")
    result = estimate(TOPReward(backend, num_frames=30, num_prefixes=10, cache=False), [trajectory])
    assert result.requests == 10 and result.output_tokens == 10
    assert result.images == sum(end + 1 for end in prefix_ends(30, 10))
    assert openai_server.count == 0


@pytest.fixture
def thirty_frame_folder(tmp_path):
    folder = tmp_path / "episode"
    folder.mkdir()
    for i, frame in enumerate(frames(30, (320, 240))):
        Image.fromarray(frame).save(folder / f"frame_{i}.png")
    return folder


def test_cli_dry_run_on_a_30_frame_trajectory(gemini_server, thirty_frame_folder, capsys, monkeypatch):
    monkeypatch.setenv("GEMINI_API_KEY", "test-key")
    code = main(["predict", str(thirty_frame_folder), "--task", "open the drawer", "--model", "gemini-2.5-flash",
                 "--base-url", gemini_server.base_url, "--dry-run"])
    out = capsys.readouterr().out
    assert code == 0 and gemini_server.count == 0
    assert "images         31" in out
    assert "input tokens   ~" in out and "output tokens  ~1,220" in out
    assert "cost           ~$" in out
