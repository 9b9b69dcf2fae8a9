"""The single-frame VQA ablation: one frame (plus the anchor) per query, through the Client.

Against a local OpenAI-protocol server whose scripted "model" reads a frame's time index
from its grey level, and against the replay server answering with recorded Gemini values.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from gvl.backends.openai import OpenAIBackend
from gvl.cache import ResponseCache
from gvl.client import Client, RetryPolicy
from gvl.estimators import make_estimator
from gvl.estimators.single_frame import SingleFrame
from gvl.sources import load_trajectory
from gvl.types import Trajectory
from tests.conftest import shared_path
from tests.frames import frame_time, grey_episode
from tests.gvl_site import load_recorded, recorded_files
from tests.openai_server import error, ok, openai_server  # noqa: F401

T = 20  # frames in the test episode


def episode(n: int = T) -> np.ndarray:
    return grey_episode(n)


def time_of(image: bytes, n: int = T) -> int:
    return frame_time(image, n)


def truthful(request):
    """Progress t/(T-1) of the last image, under the label the text before it gave."""
    t = time_of(request.images[-1])
    return ok(f"Frame 1: Frame Description: step {t}, Task Completion Percentages: {100 * t / (T - 1):.1f}%")


def client_for(server, tmp_path, **retry) -> Client:
    backend = OpenAIBackend("test-vlm", base_url=server.base_url, api_key="sk-test")
    return Client(backend, cache=ResponseCache(tmp_path / "cache.sqlite"),
                  retry=RetryPolicy(base_delay=0.0, max_delay=0.0, **retry))


def trajectory(task: str | None = "stack the cups"):
    return load_trajectory(episode(), task=task, id="cups")


def test_one_query_per_frame_with_the_anchor_first(openai_server, tmp_path):
    openai_server.handler = truthful
    prediction = SingleFrame(client_for(openai_server, tmp_path), num_frames=8).predict(trajectory())
    assert prediction.status == "ok" and prediction.estimator == "single-frame"
    assert prediction.voc == pytest.approx(1.0)
    assert prediction.values == pytest.approx([i / (T - 1) for i in prediction.frame_indices], abs=0.002)
    assert prediction.descriptions[3] == f"step {prediction.frame_indices[3]}"
    requests = openai_server.requests
    assert len(requests) == 8 == len(prediction.attempts)
    for request, index in zip(requests, prediction.frame_indices):
        anchor, query = request.images  # exactly two images: the anchor and the frame
        assert time_of(anchor) == 0 and time_of(query) == index
        assert request.texts[-1].endswith("Frame 1: ") and "stack the cups" in request.texts[0]
        assert "Initial robot scene" in "".join(request.texts)
    assert prediction.usage.input_tokens == 8 * 10  # the scripted server's usage, summed


def test_a_second_run_is_served_from_the_cache(openai_server, tmp_path):
    openai_server.handler = truthful
    first = SingleFrame(client_for(openai_server, tmp_path), num_frames=5).predict(trajectory())
    again = SingleFrame(client_for(openai_server, tmp_path), num_frames=5).predict(trajectory())
    assert openai_server.count == 5
    assert again.values == first.values and all(a.cached for a in again.attempts)


def test_a_refused_frame_is_reasked_then_left_missing(openai_server, tmp_path):
    def handler(request):
        if time_of(request.images[-1]) == T - 1:
            return ok("I'm sorry, I cannot estimate progress for this image.")
        return truthful(request)

    openai_server.handler = handler
    prediction = SingleFrame(client_for(openai_server, tmp_path), num_frames=4, answer_attempts=3).predict(trajectory())
    assert prediction.status == "partial" and math.isnan(prediction.values[-1])
    assert prediction.coverage == pytest.approx(0.75) and prediction.voc == pytest.approx(1.0)
    assert [a.outcome for a in prediction.attempts] == ["ok", "ok", "ok", "refused", "refused", "refused"]
    assert prediction.attempts[-1].detail.startswith(f"frame {T - 1}")
    assert openai_server.count == 6


def test_a_value_recovered_on_reask_is_used(openai_server, tmp_path):
    calls = []

    def handler(request):
        calls.append(1)
        return ok("no idea") if len(calls) == 1 else truthful(request)

    openai_server.handler = handler
    prediction = SingleFrame(client_for(openai_server, tmp_path), num_frames=3).predict(trajectory())
    assert prediction.status == "ok"
    assert [a.outcome for a in prediction.attempts] == ["unparseable", "ok", "ok", "ok"]


def test_transport_failure_everywhere_is_an_error(openai_server, tmp_path):
    openai_server.handler = lambda request: error(500)
    prediction = SingleFrame(client_for(openai_server, tmp_path, max_attempts=2), num_frames=3).predict(trajectory())
    assert prediction.status == "error" and prediction.voc is None and not prediction.ok
    assert all(math.isnan(v) for v in prediction.values)
    assert [a.outcome for a in prediction.attempts] == ["server_error"] * 6


def test_without_task_the_last_frame_is_the_goal(openai_server, tmp_path):
    openai_server.handler = truthful
    SingleFrame(client_for(openai_server, tmp_path), num_frames=3).predict(trajectory(task=None))
    for request in openai_server.requests:
        goal, anchor, _ = request.images
        assert time_of(goal) == T - 1 and time_of(anchor) == 0
        assert "goal image" in request.texts[0]


def test_clipped_values_are_flagged(openai_server, tmp_path):
    openai_server.handler = lambda request: ok("Frame 1: Frame Description: x, Task Completion Percentages: 130%")
    prediction = SingleFrame(client_for(openai_server, tmp_path), num_frames=2).predict(trajectory())
    assert prediction.values == (1.0, 1.0) and "clipped" in prediction.flags


def test_made_by_name_and_bad_input_is_an_error_prediction(openai_server, tmp_path):
    estimator = make_estimator("single-frame", backend=client_for(openai_server, tmp_path), num_frames=4)
    assert isinstance(estimator, SingleFrame) and len(estimator.prompts(trajectory())) == 4
    broken = estimator.predict(Trajectory(id="no-frames", frames=_NoFrames(), task="x"))
    assert broken.status == "error" and "no frames" in broken.attempts[0].detail
    assert openai_server.count == 0


class _NoFrames:
    def __len__(self) -> int:
        return 0

    def read(self, indices):
        return []


@pytest.mark.shared
def test_replay_answers_give_the_recorded_voc(replay, tmp_path):
    """The replay server answers each lone frame with Gemini's recorded value for it."""
    recorded = min((load_recorded(p) for p in recorded_files(shared_path("data", "gvl_site"))),
                   key=lambda r: len(r.frames))
    frames = np.stack(recorded.frames)
    backend = OpenAIBackend("gemini-replay", base_url=replay.base_url, api_key="unused")
    client = Client(backend, cache=ResponseCache(tmp_path / "cache.sqlite"), retry=RetryPolicy(base_delay=0.0))
    prediction = SingleFrame(client, num_frames=len(frames)).predict(
        load_trajectory(frames, task="complete the task", id=recorded.name))
    assert prediction.status == "ok"
    assert prediction.values == pytest.approx([v / 100 for v in recorded.values], abs=0.006)
    assert prediction.voc == pytest.approx(recorded.voc, abs=0.02)
    assert replay.stats()["requests"] == len(frames)
