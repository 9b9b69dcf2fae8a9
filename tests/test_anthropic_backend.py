"""The Anthropic backend against a local server speaking the Messages API wire format."""
from __future__ import annotations

import pickle

import pytest

from gvl.backends.anthropic import AnthropicBackend
from gvl.errors import InputError, PermanentError, RateLimitError, ServerError
from gvl.types import ImagePart, Prompt, TextPart, Usage
from tests.wire_servers import anthropic_error, anthropic_ok, anthropic_parts, anthropic_server, grey_image  # noqa: F401

KEY = "sk-ant-test-SECRET-key-99"


def backend(server, **options) -> AnthropicBackend:
    return AnthropicBackend("claude-sonnet-4-5", api_key=KEY, base_url=server.base_url, timeout=5, **options)


def prompt() -> Prompt:
    return Prompt((TextPart("Initial robot scene: "), ImagePart(grey_image(10)), TextPart(""),
                   TextPart("\nFrame 1: "), ImagePart(grey_image(200), "image/jpeg")), system="Be an expert.")


def test_request_shape(anthropic_server):
    backend(anthropic_server, max_tokens=777).complete(prompt())
    (request,) = anthropic_server.requests
    assert anthropic_server.problems == []
    assert request.body["model"] == "claude-sonnet-4-5" and request.body["max_tokens"] == 777
    assert request.body["system"] == "Be an expert."
    assert "temperature" not in request.body
    assert [m["role"] for m in request.body["messages"]] == ["user"]
    # the empty text part is left out: the API refuses empty text blocks
    assert [kind for kind, _ in anthropic_parts(request.body)] == ["text", "image", "text", "image"]
    assert KEY in (request.headers.get("x-api-key", "") + request.headers.get("authorization", ""))


def test_temperature_is_sent_only_when_asked(anthropic_server):
    backend(anthropic_server, temperature=0.0).complete(prompt())
    assert anthropic_server.requests[0].body["temperature"] == 0.0


def test_usage_counts_cached_input(anthropic_server):
    reply = anthropic_ok("Frame 1: 40%", usage=(100, 7))
    reply.body["usage"].update(cache_creation_input_tokens=20, cache_read_input_tokens=5)
    anthropic_server.enqueue(reply)
    completion = backend(anthropic_server).complete(prompt())
    assert completion.usage == Usage(125, 7) and completion.finish_reason == "stop"


@pytest.mark.parametrize("stop, finish", [("max_tokens", "length"), ("refusal", "content_filter"),
                                          ("end_turn", "stop"), ("pause_turn", "pause_turn")])
def test_stop_reasons(anthropic_server, stop, finish):
    anthropic_server.enqueue(anthropic_ok("", stop_reason=stop))
    assert backend(anthropic_server).complete(prompt()).finish_reason == finish


@pytest.mark.parametrize("status, error", [(529, ServerError), (401, PermanentError), (404, PermanentError)])
def test_status_codes(anthropic_server, status, error):
    anthropic_server.enqueue(anthropic_error(status))
    with pytest.raises(error):
        backend(anthropic_server).complete(prompt())
    assert anthropic_server.count == 1  # the SDK's own retries are off


def test_http_date_retry_after(anthropic_server):
    anthropic_server.enqueue(anthropic_error(429, headers={"retry-after": "Wed, 21 Oct 2015 07:28:00 GMT"}))
    with pytest.raises(RateLimitError) as caught:
        backend(anthropic_server).complete(prompt())
    assert caught.value.retry_after == 0.0  # a date in the past: retry now


def test_secret_stays_out_of_cache_key_and_repr_and_pickles(anthropic_server):
    b = backend(anthropic_server)
    assert KEY not in repr(b.cache_key()) and KEY not in repr(b)
    clone = pickle.loads(pickle.dumps(b))
    assert clone.cache_key() == b.cache_key()
    assert "Frame 1:" in clone.complete(prompt()).text


def test_missing_key_is_an_input_error(monkeypatch):
    monkeypatch.delenv("ANTHROPIC_API_KEY", raising=False)
    monkeypatch.delenv("ANTHROPIC_AUTH_TOKEN", raising=False)
    with pytest.raises(InputError, match="ANTHROPIC_API_KEY"):
        AnthropicBackend("claude-sonnet-4-5")


def test_key_from_the_environment(anthropic_server, monkeypatch):
    monkeypatch.setenv("ANTHROPIC_API_KEY", KEY)
    AnthropicBackend("claude-sonnet-4-5", base_url=anthropic_server.base_url).complete(prompt())
    headers = anthropic_server.requests[0].headers
    assert KEY in headers.get("x-api-key", "") + headers.get("authorization", "")
