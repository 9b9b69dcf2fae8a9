"""SuccessVQA and SuccessVQA-CoT: the whole video in order, one yes/no, its confidence."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gvl.backends.openai import OpenAIBackend
from gvl.cache import ResponseCache
from gvl.client import Client, RetryPolicy
from gvl.estimators import make_estimator
from gvl.estimators.success_vqa import (
    CONFIDENCE_OPTIONS,
    SuccessVQA,
    SuccessVQACoT,
    parse_yes_no,
    yes_probability,
)
from gvl.sources import load_trajectory
from gvl.types import TokenLogprob
from tests.frames import frame_time, grey_episode
from tests.openai_server import error, ok, openai_server  # noqa: F401

T = 24


def episode(n: int = T) -> np.ndarray:
    return grey_episode(n)


def time_of(image: bytes, n: int = T) -> int:
    return frame_time(image, n)


def client_for(server, tmp_path, **backend_options) -> Client:
    backend = OpenAIBackend("test-vlm", base_url=server.base_url, api_key="sk-test", **backend_options)
    return Client(backend, cache=ResponseCache(tmp_path / "cache.sqlite"),
                  retry=RetryPolicy(base_delay=0.0, max_delay=0.0, max_attempts=2))


def trajectory(task: str | None = "put the bowl in the rack", goal=None):
    return load_trajectory(episode(), task=task, id="bowl", goal=goal)


def token(text: str, logprob: float, top: dict[str, float] | None = None) -> dict:
    """One entry of OpenAI's `logprobs.content`."""
    alternatives = [{"token": t, "logprob": lp, "bytes": list(t.encode())} for t, lp in (top or {}).items()]
    return {"token": text, "logprob": logprob, "bytes": list(text.encode()), "top_logprobs": alternatives}


# ----------------------------------------------------------------------------- the request


def test_the_whole_video_is_shown_once_in_time_order(openai_server, tmp_path):
    openai_server.enqueue(ok("Yes."))
    prediction = SuccessVQA(client_for(openai_server, tmp_path), num_frames=10).predict(trajectory())
    (request,) = openai_server.requests
    assert [time_of(i) for i in request.images] == list(prediction.frame_indices)
    assert prediction.frame_indices == tuple(sorted(prediction.frame_indices)) and len(prediction.frame_indices) == 10
    text = "".join(request.texts)
    assert "Did the robot successfully complete the task of put the bowl in the rack?" in text
    assert "single word: yes or no" in text and "Answer: yes" not in text
    assert [t for t in request.texts if t.strip().startswith("Frame")][0].strip() == "Frame 1:"


def test_cot_asks_for_reasoning_before_the_answer(openai_server, tmp_path):
    openai_server.enqueue(ok("The robot lifts the bowl and places it in the rack.\nAnswer: yes"))
    prediction = SuccessVQACoT(client_for(openai_server, tmp_path), num_frames=6).predict(trajectory())
    text = "".join(openai_server.requests[0].texts)
    assert "step by step" in text and '"Answer: yes" or "Answer: no"' in text
    assert prediction.estimator == "success-vqa-cot" and "answer:yes" in prediction.flags


def test_a_goal_image_stands_for_a_missing_task(openai_server, tmp_path):
    openai_server.enqueue(ok("No"))
    goal = np.full((32, 40, 3), 245, np.uint8)
    SuccessVQA(client_for(openai_server, tmp_path), num_frames=4).predict(trajectory(task=None, goal=goal))
    request = openai_server.requests[0]
    assert len(request.images) == 5 and time_of(request.images[0]) == T - 1
    assert "task shown in the goal image" in "".join(request.texts)


# ----------------------------------------------------------------------------- the prediction


def test_a_judgement_is_not_a_value_curve(openai_server, tmp_path):
    openai_server.enqueue(ok("No, the bowl is still on the table."))
    prediction = SuccessVQA(client_for(openai_server, tmp_path), num_frames=5).predict(trajectory())
    assert prediction.status == "ok" and prediction.voc is None
    assert len(prediction.values) == 5 and all(math.isnan(v) for v in prediction.values)
    assert prediction.flags == ("answer:no", "confidence:none")
    assert prediction.success_probability == 0.0
    assert prediction.raw == "No, the bowl is still on the table."
    assert prediction.usage.output_tokens == 5


def test_logprobs_give_a_confidence(openai_server, tmp_path):
    openai_server.enqueue(ok("Yes", logprobs=[token("Yes", math.log(0.8), {"Yes": math.log(0.8), "No": math.log(0.15),
                                                                         "yes": math.log(0.02)})]))
    estimator = SuccessVQA(client_for(openai_server, tmp_path, **CONFIDENCE_OPTIONS), num_frames=4)
    prediction = estimator.predict(trajectory())
    assert openai_server.requests[0].body["logprobs"] is True
    assert prediction.success_probability == pytest.approx(0.82 / 0.97, abs=1e-5)
    assert "confidence:logprobs" in prediction.flags and "answer:yes" in prediction.flags


def test_cot_confidence_is_read_at_the_verdict_not_in_the_reasoning(openai_server, tmp_path):
    pieces = [token("There", -0.1), token(" is", -0.1), token(" no", math.log(0.9), {" no": math.log(0.9), " a": -3.0}),
              token(" cup", -0.1), token(" left", -0.1), token(".\nAnswer:", -0.01),
              token(" yes", math.log(0.6), {" yes": math.log(0.6), " no": math.log(0.3)})]
    text = "".join(p["token"] for p in pieces)
    openai_server.enqueue(ok(text, logprobs=pieces))
    prediction = SuccessVQACoT(client_for(openai_server, tmp_path, **CONFIDENCE_OPTIONS), num_frames=4).predict(trajectory())
    assert prediction.success_probability == pytest.approx(2 / 3, abs=1e-5)


def test_a_refusal_is_reasked_then_classified(openai_server, tmp_path):
    openai_server.handler = lambda request: ok("I'm sorry, I can't help with judging this video.")
    prediction = SuccessVQA(client_for(openai_server, tmp_path), num_frames=4, answer_attempts=2).predict(trajectory())
    assert prediction.status == "refused" and not prediction.ok
    assert [a.outcome for a in prediction.attempts] == ["refused", "refused"]
    assert prediction.success_probability is None and openai_server.count == 2


def test_transport_failure_is_an_error(openai_server, tmp_path):
    openai_server.handler = lambda request: error(503)
    prediction = SuccessVQA(client_for(openai_server, tmp_path), num_frames=4).predict(trajectory())
    assert prediction.status == "error" and [a.outcome for a in prediction.attempts] == ["server_error"] * 2


def test_a_cached_answer_makes_no_request(openai_server, tmp_path):
    openai_server.handler = lambda request: ok("yes")
    SuccessVQA(client_for(openai_server, tmp_path), num_frames=4).predict(trajectory())
    again = SuccessVQA(client_for(openai_server, tmp_path), num_frames=4).predict(trajectory())
    assert openai_server.count == 1 and again.attempts[0].cached and "answer:yes" in again.flags


def test_made_by_name(openai_server, tmp_path):
    client = client_for(openai_server, tmp_path)
    assert isinstance(make_estimator("success-vqa", backend=client), SuccessVQA)
    cot = make_estimator("success-vqa-cot", backend=client, num_frames=3)
    assert isinstance(cot, SuccessVQACoT) and len(cot.prompts(trajectory())[0].images) == 3


# ----------------------------------------------------------------------------- reading answers


@pytest.mark.parametrize("text, expected", [
    ("Yes", True), ("yes.", True), ("**No**", False), ("No, the drawer stays open.", False),
    ('"Yes" - the laptop is closed', True),
    ("The robot grasps the banana but drops it; there is no handover.\nAnswer: No", False),
    ("Step 1: no bowl in the rack yet. Step 2: the bowl is placed.\n\n**Final answer:** yes", True),
    ("Reasoning... the task is done.\nYes", True),
    ("The robot did succeed, yes.", True),
    ("Answer: yes\n\nActually, looking again, Answer: no", False),
])
def test_yes_no_is_read_where_the_model_put_it(text, expected):
    read = parse_yes_no(text)
    assert read.status == "ok" and read.answer is expected
    assert text[read.offset:read.offset + 3].lower() in ("yes", "no", "no*", "no,", "no.", "no ")


@pytest.mark.parametrize("text, status", [
    ("I'm sorry, but I cannot determine that from these images.", "refused"),
    ("As an AI, I am unable to watch videos.", "refused"),
    ("The robot moves its arm.", "unparseable"),
    ("Yes and no: the bowl is placed but the rack falls.", "unparseable"),
    ("", "unparseable"),
    ("Nothing happened; nobody knows.", "unparseable"),
])
def test_answers_without_a_verdict_are_classified(text, status):
    read = parse_yes_no(text)
    assert read.status == status and read.answer is None


@given(st.text())
def test_reading_never_raises(text):
    read = parse_yes_no(text)
    assert read.status in ("ok", "refused", "unparseable")
    assert (read.answer is None) == (read.status != "ok")


def test_confidence_needs_both_answers_among_the_alternatives():
    read = parse_yes_no("yes")
    alone = (TokenLogprob("yes", -0.05, (("yes", -0.05), ("Sure", -3.0))),)
    assert yes_probability(alone, "yes", read) == (1.0, False)
    assert yes_probability((), "yes", read) == (None, False)
