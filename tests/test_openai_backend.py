"""The OpenAI-protocol backend against a real local server: request shape, answers, errors."""
from __future__ import annotations

import email.utils
import io
import pickle
import random
import re
import socket
import time

import pytest
from PIL import Image

from gvl.backends.base import retry_after_seconds
from gvl.backends.openai import OpenAIBackend
from gvl.errors import (
    ConnectionFailure,
    InputError,
    PermanentError,
    RateLimitError,
    RequestTimeout,
    ServerError,
)
from gvl.types import Completion, ImagePart, Prompt, TextPart, TokenLogprob, Usage
from tests.openai_server import Reply, drop, error, hang, ok, openai_server  # noqa: F401

KEY = "sk-test-SECRET-4242-do-not-leak"


def jpeg(color: tuple[int, int, int], size: int = 8) -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (size, size), color).save(buffer, format="JPEG")
    return buffer.getvalue()


def backend_for(server, **options) -> OpenAIBackend:
    options.setdefault("api_key", KEY)
    return OpenAIBackend("test-model", base_url=server.base_url, **options)


PROMPT = Prompt(
    parts=(
        TextPart("Initial robot scene:"),
        ImagePart(jpeg((255, 0, 0))),
        TextPart("Frame 1:"),
        ImagePart(jpeg((0, 255, 0)), mime_type="image/png"),
        ImagePart(jpeg((0, 0, 255))),
        TextPart("Answer now."),
    ),
    system="You are an expert roboticist.",
)


# ----------------------------------------------------------------------------- request shape


def test_request_interleaves_text_and_images_in_prompt_order(openai_server):
    backend_for(openai_server, temperature=0.25, max_tokens=77).complete(PROMPT)
    (request,) = openai_server.requests
    assert request.path == "/v1/chat/completions"
    assert request.body["model"] == "test-model"
    assert request.body["temperature"] == 0.25
    assert request.body["max_tokens"] == 77  # not OpenAI itself: the classic parameter name
    assert request.messages[0] == {"role": "system", "content": "You are an expert roboticist."}
    assert [m["role"] for m in request.messages] == ["system", "user"]
    kinds = [p["type"] for p in request.user_parts]
    assert kinds == ["text", "image_url", "text", "image_url", "image_url", "text"]
    assert request.texts == ["Initial robot scene:", "Frame 1:", "Answer now."]
    assert request.images == [p.data for p in PROMPT.images]
    urls = [p["image_url"]["url"] for p in request.user_parts if p["type"] == "image_url"]
    assert [u.split(";")[0] for u in urls] == ["data:image/jpeg", "data:image/png", "data:image/jpeg"]


def test_key_travels_only_in_the_authorization_header(openai_server):
    backend_for(openai_server).complete(PROMPT)
    (request,) = openai_server.requests
    assert request.headers["authorization"] == f"Bearer {KEY}"
    assert KEY.encode() not in request.raw


def test_no_system_message_without_system_text(openai_server):
    backend_for(openai_server).complete(Prompt((TextPart("hello"),)))
    assert [m["role"] for m in openai_server.requests[0].messages] == ["user"]


def test_openai_itself_gets_max_completion_tokens_and_none_omits_parameters():
    official = OpenAIBackend("gpt-4o", api_key=KEY, max_tokens=50).request(PROMPT)
    assert official["max_completion_tokens"] == 50 and "max_tokens" not in official
    bare = OpenAIBackend("o3", api_key=KEY, temperature=None, max_tokens=None).request(PROMPT)
    assert "temperature" not in bare and "max_completion_tokens" not in bare and "max_tokens" not in bare


def test_extra_body_and_logprob_options_reach_the_server(openai_server):
    backend_for(openai_server, logprobs=True, top_logprobs=3, extra_body={"top_k": 20}).complete(PROMPT)
    body = openai_server.requests[0].body
    assert body["logprobs"] is True and body["top_logprobs"] == 3 and body["top_k"] == 20


@pytest.mark.parametrize("api", ["chat", "responses"])
def test_sends_what_the_sdks_own_create_sends(openai_server, api):
    """The backend posts its body by hand (skipping `create`'s type transform, for speed):
    the server must get the request `create` sends: the same JSON, its length, the same headers."""
    import openai

    backend = backend_for(openai_server, api=api, logprobs=True, top_logprobs=2, extra_body={"top_k": 20})
    backend.complete(PROMPT)
    arguments = {k: v for k, v in backend.request(PROMPT).items() if k != "top_k"}
    sdk = openai.OpenAI(api_key=KEY, base_url=openai_server.base_url, max_retries=0)
    (sdk.responses if api == "responses" else sdk.chat.completions).create(**arguments, extra_body={"top_k": 20})
    ours, theirs = openai_server.requests
    assert (ours.method, ours.path, ours.body) == (theirs.method, theirs.path, theirs.body)  # keys in another order
    assert ours.body["top_k"] == 20 and ours.body["model"] == "test-model"
    dropped = {"x-stainless-retry-count", "x-stainless-read-timeout"}  # per attempt
    assert {k: v for k, v in ours.headers.items() if k not in dropped} == \
        {k: v for k, v in theirs.headers.items() if k not in dropped}


# ----------------------------------------------------------------------------- answers


def test_answer_text_usage_model_and_finish_reason(openai_server):
    openai_server.enqueue(ok("Frame 1: Frame Description: x, Task Completion Percentages: 40%",
                             usage=(1234, 56), model="served-model", finish_reason="length"))
    completion = backend_for(openai_server).complete(PROMPT)
    assert completion == Completion(
        text="Frame 1: Frame Description: x, Task Completion Percentages: 40%",
        usage=Usage(input_tokens=1234, output_tokens=56), model="served-model", finish_reason="length",
    )


def test_missing_usage_is_zero_and_empty_content_is_empty_text(openai_server):
    openai_server.enqueue(ok(None, usage=None, finish_reason="content_filter"))
    completion = backend_for(openai_server).complete(PROMPT)
    assert completion.text == "" and completion.usage == Usage() and completion.finish_reason == "content_filter"


def test_structured_refusal_becomes_the_text(openai_server):
    openai_server.enqueue(ok(None, refusal="I can't help with that."))
    assert backend_for(openai_server).complete(PROMPT).text == "I can't help with that."


def test_logprobs_map_to_token_logprobs_with_alternatives(openai_server):
    content = [
        {"token": "4", "logprob": -0.1, "bytes": [52], "top_logprobs": [
            {"token": "4", "logprob": -0.1, "bytes": [52]}, {"token": "5", "logprob": -2.5, "bytes": [53]}]},
        {"token": "0", "logprob": -0.01, "bytes": [48], "top_logprobs": []},
    ]
    openai_server.enqueue(ok("40", logprobs=content))
    completion = backend_for(openai_server, logprobs=True, top_logprobs=2).complete(PROMPT)
    assert completion.logprobs == (
        TokenLogprob("4", -0.1, (("4", -0.1), ("5", -2.5))),
        TokenLogprob("0", -0.01, ()),
    )


def test_no_logprobs_is_none(openai_server):
    assert backend_for(openai_server).complete(PROMPT).logprobs is None


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("reply", "expected", "retry_after"),
    [
        (error(429, headers={"Retry-After": "2"}), RateLimitError, 2.0),
        (error(429, headers={"retry-after-ms": "1500"}), RateLimitError, 1.5),
        (error(429), RateLimitError, None),
        (error(500), ServerError, None),
        (error(503, headers={"Retry-After": "4"}), ServerError, 4.0),
        (error(408), RequestTimeout, None),
        (Reply(200, "this is not JSON"), ServerError, None),
        (Reply(200, {"error": {"message": "upstream provider failed"}}), ServerError, None),
    ],
)
def test_transient_failures_map_to_transient_errors(openai_server, reply, expected, retry_after):
    openai_server.enqueue(reply)
    with pytest.raises(expected) as caught:
        backend_for(openai_server).complete(PROMPT)
    assert caught.value.retry_after == retry_after
    assert openai_server.count == 1  # the SDK's own retries are off: gvl.client retries


@pytest.mark.parametrize("status", [400, 401, 403, 404, 422])
def test_client_errors_are_permanent(openai_server, status):
    openai_server.enqueue(error(status, f"rejected with {status}"))
    with pytest.raises(PermanentError, match=f"HTTP {status}.*rejected with {status}"):
        backend_for(openai_server).complete(PROMPT)
    assert openai_server.count == 1


def test_error_messages_never_contain_the_key(openai_server):
    openai_server.enqueue(error(401, f"Incorrect API key provided: {KEY}"))
    with pytest.raises(PermanentError) as caught:
        backend_for(openai_server).complete(PROMPT)
    assert KEY not in str(caught.value) and "[redacted]" in str(caught.value)


def test_keys_of_any_shape_are_scrubbed(openai_server):
    """A self-hosted server's token (vLLM --api-key) looks like nothing in particular."""
    openai_server.enqueue(error(401, "token local-token-7777 is not allowed"))
    with pytest.raises(PermanentError) as caught:
        backend_for(openai_server, api_key="local-token-7777").complete(PROMPT)
    assert "local-token-7777" not in str(caught.value)


def test_a_hang_past_the_timeout_is_a_request_timeout(openai_server):
    openai_server.enqueue(hang(5.0))
    start = time.monotonic()
    with pytest.raises(RequestTimeout):
        backend_for(openai_server, timeout=0.3).complete(PROMPT)
    assert time.monotonic() - start < 3.0


def test_a_dropped_connection_is_a_connection_failure(openai_server):
    openai_server.enqueue(drop())
    with pytest.raises(ConnectionFailure, match="disconnected"):
        backend_for(openai_server).complete(PROMPT)


def test_nothing_listening_is_a_connection_failure():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(ConnectionFailure):
        OpenAIBackend("m", base_url=f"http://127.0.0.1:{port}/v1", timeout=2).complete(PROMPT)


def test_retry_after_as_http_date():
    later = email.utils.formatdate(time.time() + 30, usegmt=True)
    assert 25 <= retry_after_seconds({"retry-after": later}) <= 31
    assert retry_after_seconds({"retry-after": "soon"}) is None
    assert retry_after_seconds({"retry-after": "inf"}) is None and retry_after_seconds({"retry-after-ms": "nan"}) is None
    assert retry_after_seconds({}) is None


# ----------------------------------------------------------------------------- configuration


def test_key_and_base_url_from_the_environment(openai_server, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-from-env-123456")
    monkeypatch.setenv("OPENAI_BASE_URL", openai_server.base_url)
    backend = OpenAIBackend("test-model")
    backend.complete(PROMPT)
    assert backend.cache_key()["base_url"] == openai_server.base_url
    assert openai_server.requests[0].headers["authorization"] == "Bearer sk-from-env-123456"


def test_self_hosted_server_needs_no_key(openai_server, monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    OpenAIBackend("test-model", base_url=openai_server.base_url).complete(PROMPT)
    assert openai_server.count == 1


def test_openai_without_a_key_is_a_clear_input_error(monkeypatch):
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    with pytest.raises(InputError, match="OPENAI_API_KEY"):
        OpenAIBackend("gpt-4o")


def test_cache_key_names_settings_but_no_credentials():
    backend = OpenAIBackend("m", base_url="https://user:pw@example.org/v1?key=abc", api_key=KEY, temperature=0.5)
    key = backend.cache_key()
    assert key["model"] == "m" and key["temperature"] == 0.5 and key["max_tokens"] == 4096
    assert key["base_url"] == "https://example.org/v1"
    assert KEY not in repr(key) and "pw" not in repr(key) and "abc" not in repr(key)
    assert KEY not in repr(backend) and "pw" not in repr(backend) and "abc" not in repr(backend)


def test_backend_survives_pickling_for_worker_processes(openai_server):
    backend = pickle.loads(pickle.dumps(backend_for(openai_server, temperature=0.7)))
    assert backend.cache_key()["temperature"] == 0.7
    backend.complete(PROMPT)
    assert openai_server.requests[0].headers["authorization"] == f"Bearer {KEY}"


# ----------------------------------------------------------------------------- the replay server


def test_a_recorded_trajectory_through_the_replay_server(replay):
    from tests.conftest import shared_path
    from tests.gvl_site import load_recorded

    recorded = load_recorded(shared_path("data", "gvl_site", "oxe_utokyo_xarm_bimanual_converted_externally_to_rlds_41.json"))
    order = list(range(len(recorded.frames)))
    random.Random(0).shuffle(order)

    def encoded(frame) -> ImagePart:
        buffer = io.BytesIO()
        Image.fromarray(frame).save(buffer, format="JPEG", quality=90)
        return ImagePart(buffer.getvalue())

    parts: list = [TextPart("Initial robot scene:"), encoded(recorded.frames[0])]
    for label, index in enumerate(order, 1):
        parts += [TextPart(f"Frame {label}:"), encoded(recorded.frames[index])]
    completion = OpenAIBackend("replay-gemini-1.5-pro", base_url=replay.base_url).complete(Prompt(tuple(parts)))

    answers = re.findall(r"Frame (\d+): Frame Description: .*, Task Completion Percentages: (\d+)%", completion.text)
    assert len(answers) == len(order)
    by_time = {order[int(label) - 1]: float(value) for label, value in answers}
    assert by_time == {i: float(round(v)) for i, v in enumerate(recorded.values)}
    assert completion.usage.input_tokens > 0 and completion.usage.output_tokens > 0
    assert completion.finish_reason == "stop"


# ----------------------------------------------------------------------------- the Responses API


def test_responses_request_shape_and_answer(openai_server):
    openai_server.enqueue(ok("Frame 1: Frame Description: x, Task Completion Percentages: 40%",
                             usage=(1234, 56), model="o4-mini-2025", finish_reason="length"))
    backend = backend_for(openai_server, api="responses", temperature=None, max_tokens=2048)
    completion = backend.complete(PROMPT)
    (request,) = openai_server.requests
    assert request.path == "/v1/responses"
    body = request.body
    assert "messages" not in body and "temperature" not in body and body["max_output_tokens"] == 2048
    assert body["store"] is False and body["instructions"] == PROMPT.system
    assert [p["type"] for p in body["input"][0]["content"]] == [
        "input_text" if isinstance(p, TextPart) else "input_image" for p in PROMPT.parts]
    assert completion == Completion(  # an answer cut at max_output_tokens is "length", as in chat
        text="Frame 1: Frame Description: x, Task Completion Percentages: 40%",
        usage=Usage(input_tokens=1234, output_tokens=56), model="o4-mini-2025", finish_reason="length",
    )
    assert backend.cache_key()["api"] == "responses" and "api" not in backend_for(openai_server).cache_key()


def test_responses_logprobs_refusal_and_failed_responses(openai_server):
    content = [{"token": "4", "logprob": -0.1, "bytes": [52],
                "top_logprobs": [{"token": "4", "logprob": -0.1, "bytes": [52]}]}]
    openai_server.enqueue(
        ok("4", logprobs=content), ok(None, refusal="I can't help with that."),
        Reply(200, {"id": "resp-x", "object": "response", "created_at": 0, "model": "m", "status": "failed",
                    "error": {"code": "server_error", "message": "boom"}, "output": []}),
        Reply(200, {"id": "resp-y", "object": "response", "created_at": 0, "model": "m", "status": "failed",
                    "error": {"code": "invalid_prompt", "message": "no"}, "output": []}),
    )
    backend = backend_for(openai_server, api="responses", logprobs=True, top_logprobs=1)
    assert backend.complete(PROMPT).logprobs == (TokenLogprob("4", -0.1, (("4", -0.1),)),)
    assert openai_server.requests[0].body["include"] == ["message.output_text.logprobs"]
    assert backend.complete(PROMPT).text == "I can't help with that."
    with pytest.raises(ServerError, match="boom"):
        backend.complete(PROMPT)
    with pytest.raises(PermanentError, match="invalid_prompt"):
        backend.complete(PROMPT)
    with pytest.raises(InputError, match="chat or responses"):
        OpenAIBackend("m", base_url=openai_server.base_url, api="assistants")


def test_openai_api_flag_reaches_the_backend_and_is_refused_elsewhere(openai_server, tmp_path, monkeypatch):
    import numpy as np

    from gvl.cli import main
    from gvl.settings import ClientSettings
    from tests.frames import grey_episode

    monkeypatch.setenv("GVL_CACHE_DIR", str(tmp_path / "cache"))
    np.save(tmp_path / "ep.npy", grey_episode(4))
    main(["predict", str(tmp_path / "ep.npy"), "--task", "t", "--model", "openai:m", "--base-url",
          openai_server.base_url, "--openai-api", "responses", "--num-frames", "4", "--answer-attempts", "1"])
    assert [r.path for r in openai_server.requests] == ["/v1/responses"]
    with pytest.raises(InputError, match="OpenAI backend"):
        ClientSettings(model="gemini-2.5-flash", openai_api="responses").make_backend()
