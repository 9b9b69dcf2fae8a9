"""The Gemini backend against a local server speaking Gemini's REST wire format."""
from __future__ import annotations

import pickle

import pytest

from gvl.backends.gemini import GeminiBackend
from gvl.errors import InputError, PermanentError, RateLimitError, ServerError
from gvl.types import ImagePart, Prompt, TextPart, Usage
from tests.openai_server import drop
from tests.wire_servers import (  # noqa: F401
    gemini_error,
    gemini_ok,
    gemini_parts,
    gemini_prompt_blocked,
    gemini_server,
    grey_image,
)

KEY = "gemini-test-SECRET-key-77"


def backend(server, **options) -> GeminiBackend:
    return GeminiBackend("gemini-2.5-flash", api_key=KEY, base_url=server.base_url, timeout=5, **options)


def prompt() -> Prompt:
    return Prompt((TextPart("Initial robot scene: "), ImagePart(grey_image(10)), TextPart("\nFrame 1: "),
                   ImagePart(grey_image(200))), system="You are an expert roboticist.")


def test_request_is_one_user_turn_with_system_instruction_and_config(gemini_server):
    backend(gemini_server, thinking_budget=0).complete(prompt())
    (request,) = gemini_server.requests
    assert gemini_server.problems == []
    assert request.path == "/v1/models/gemini-2.5-flash:generateContent" or "v1beta" in request.path
    assert request.headers["x-goog-api-key"] == KEY
    assert [c["role"] for c in request.body["contents"]] == ["user"]
    assert request.body["systemInstruction"]["parts"] == [{"text": "You are an expert roboticist."}]
    config = request.body["generationConfig"]
    assert config["temperature"] == 0.0 and config["maxOutputTokens"] == 4096
    thinking = config["thinkingConfig"]
    assert thinking.get("thinkingBudget", thinking.get("thinking_budget")) == 0
    assert [kind for kind, _ in gemini_parts(request.body)] == ["text", "image", "text", "image"]


def test_thinking_tokens_are_billed_as_output(gemini_server):
    gemini_server.enqueue(gemini_ok("Frame 1: 40%", usage=(1000, 20), thoughts=300))
    completion = backend(gemini_server).complete(prompt())
    assert completion.usage == Usage(1000, 320)
    assert completion.finish_reason == "stop" and completion.text == "Frame 1: 40%"


@pytest.mark.parametrize("reason, finish", [("MAX_TOKENS", "length"), ("SAFETY", "content_filter"),
                                            ("PROHIBITED_CONTENT", "content_filter"), ("OTHER", "other")])
def test_finish_reasons_map_to_openai_vocabulary(gemini_server, reason, finish):
    gemini_server.enqueue(gemini_ok("", finish_reason=reason))
    completion = backend(gemini_server).complete(prompt())
    assert completion.finish_reason == finish and completion.text == ""


def test_blocked_prompt_is_an_empty_filtered_answer(gemini_server):
    gemini_server.enqueue(gemini_prompt_blocked())
    completion = backend(gemini_server).complete(prompt())
    assert completion.text == "" and completion.finish_reason == "content_filter"


def test_retry_info_in_the_error_body_gives_the_wait(gemini_server):
    gemini_server.enqueue(gemini_error(429, retry_delay="13s"))
    with pytest.raises(RateLimitError) as caught:
        backend(gemini_server).complete(prompt())
    assert caught.value.retry_after == 13.0


@pytest.mark.parametrize("status, error", [(503, ServerError), (400, PermanentError), (403, PermanentError)])
def test_status_codes(gemini_server, status, error):
    gemini_server.enqueue(gemini_error(status))
    with pytest.raises(error):
        backend(gemini_server).complete(prompt())


def test_the_sdk_does_not_retry(gemini_server):
    gemini_server.enqueue(gemini_error(503), drop())
    with pytest.raises(ServerError):
        backend(gemini_server).complete(prompt())
    assert gemini_server.count == 1


def test_key_from_environment_and_never_in_cache_key_or_repr(gemini_server, monkeypatch):
    monkeypatch.delenv("GEMINI_API_KEY", raising=False)
    monkeypatch.setenv("GOOGLE_API_KEY", KEY)
    b = GeminiBackend("gemini-2.5-flash", base_url=gemini_server.base_url)
    b.complete(prompt())
    assert gemini_server.requests[0].headers["x-goog-api-key"] == KEY
    assert KEY not in repr(b.cache_key()) and KEY not in repr(b)


def test_malformed_retry_info_is_no_wait_rather_than_a_crash(gemini_server):
    gemini_server.enqueue(gemini_error(429, retry_delay="1.2.3s"))
    with pytest.raises(RateLimitError) as caught:
        backend(gemini_server).complete(prompt())
    assert caught.value.retry_after is None


def test_missing_key_is_an_input_error(monkeypatch):
    monkeypatch.delenv("GEMINI_API_KEY", raising=False)
    monkeypatch.delenv("GOOGLE_API_KEY", raising=False)
    with pytest.raises(InputError, match="GEMINI_API_KEY"):
        GeminiBackend("gemini-2.5-flash")


def test_pickles_for_ray_workers(gemini_server):
    clone = pickle.loads(pickle.dumps(backend(gemini_server)))
    assert clone.cache_key() == backend(gemini_server).cache_key()
    assert clone.complete(prompt()).text.startswith("Frame 1:")
