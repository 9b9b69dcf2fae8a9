"""The client around a real backend and a real local server: retries, cache, limits, cost, secrets."""
from __future__ import annotations

import io
import pickle
import logging
import threading
from concurrent.futures import ThreadPoolExecutor

import pydantic
import pytest
from hypothesis import given, strategies as st
from PIL import Image

from gvl.backends.openai import OpenAIBackend
from gvl.cache import ResponseCache
from gvl.client import Client, RetryPolicy
from gvl.errors import InputError, PermanentError, RequestTimeout, ServerError
from gvl.types import ImagePart, Prompt, TextPart, Usage
from tests.openai_server import ContinuationScorer, drop, error, hang, ok, openai_server, scored  # noqa: F401

KEY = "sk-test-SECRET-4242-do-not-leak"


def jpeg() -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (64, 48), (10, 200, 30)).save(buffer, format="JPEG")
    return buffer.getvalue()


PROMPT = Prompt((TextPart("Frame 1:"), ImagePart(jpeg())), system="expert")


class Recorder:
    """A Limiter and Prices double: the client only calls these protocols."""

    counts_tokens = True

    def __init__(self):
        self.acquired: list[int] = []
        self.recorded: list[Usage] = []
        self.backoffs: list[float | None] = []

    def acquire(self, estimated_tokens: int) -> None:
        self.acquired.append(estimated_tokens)

    def record(self, usage: Usage) -> None:
        self.recorded.append(usage)

    def backoff(self, retry_after: float | None) -> None:
        self.backoffs.append(retry_after)

    def cost(self, model: str, usage: Usage) -> float | None:
        return usage.input_tokens * 1e-6 + usage.output_tokens * 4e-6


def make_client(server, sleeps: list[float], *, timeout: float = 10.0, **options) -> Client:
    backend = OpenAIBackend("test-model", base_url=server.base_url, api_key=KEY, timeout=timeout)
    return Client(backend, sleep=sleeps.append, **options)


def outcomes(exchange) -> list[str]:
    return [a.outcome for a in exchange.attempts]


# ----------------------------------------------------------------------------- retries


@pytest.mark.parametrize(("header", "value", "seconds"), [("Retry-After", "7", 7.0), ("retry-after-ms", "1500", 1.5)])
def test_rate_limit_waits_exactly_what_the_server_asks(openai_server, header, value, seconds):
    openai_server.enqueue(error(429, headers={header: value}), ok("fine"))
    sleeps: list[float] = []
    limiter = Recorder()
    exchange = make_client(openai_server, sleeps, limiter=limiter).complete(PROMPT)
    assert exchange.completion.text == "fine" and exchange.error is None
    assert outcomes(exchange) == ["rate_limited", "ok"]
    assert sleeps == [seconds]
    assert limiter.backoffs == [seconds]
    assert openai_server.count == 2


def test_a_huge_retry_after_is_capped_for_the_limiter_too(openai_server):
    """A daily-quota Retry-After must not pause every thread for a day while the client waits 5 s."""
    openai_server.enqueue(error(429, headers={"Retry-After": "86400"}), ok("fine"))
    sleeps: list[float] = []
    limiter = Recorder()
    exchange = make_client(openai_server, sleeps, limiter=limiter, retry=RetryPolicy(max_retry_after=5.0)).complete(PROMPT)
    assert exchange.ok and sleeps == [5.0] and limiter.backoffs == [5.0]


def test_server_errors_back_off_exponentially_with_jitter(openai_server):
    openai_server.enqueue(error(500), error(502), drop(), ok("fine"))
    sleeps: list[float] = []
    policy = RetryPolicy(max_attempts=4, base_delay=1.0, jitter=0.5)
    exchange = make_client(openai_server, sleeps, retry=policy).complete(PROMPT)
    assert outcomes(exchange) == ["server_error", "server_error", "connection_error", "ok"]
    assert [a.number for a in exchange.attempts] == [1, 2, 3, 4]
    assert len(sleeps) == 3
    for wait, nominal in zip(sleeps, (1.0, 2.0, 4.0)):
        assert 0.5 * nominal <= wait <= 1.5 * nominal


def test_gives_up_after_max_attempts_without_raising(openai_server):
    openai_server.handler = lambda request: error(503, "overloaded")
    sleeps: list[float] = []
    exchange = make_client(openai_server, sleeps, retry=RetryPolicy(max_attempts=3)).complete(PROMPT)
    assert exchange.completion is None and not exchange.ok
    assert isinstance(exchange.error, ServerError)
    assert outcomes(exchange) == ["server_error"] * 3
    assert "overloaded" in exchange.attempts[-1].detail
    assert len(sleeps) == 2 and openai_server.count == 3


def test_permanent_errors_are_not_retried(openai_server):
    openai_server.enqueue(error(400, "model does not support images"))
    sleeps: list[float] = []
    exchange = make_client(openai_server, sleeps).complete(PROMPT)
    assert isinstance(exchange.error, PermanentError)
    assert outcomes(exchange) == ["error"] and "does not support images" in exchange.attempts[0].detail
    assert sleeps == [] and openai_server.count == 1


def test_a_timeout_is_retried(openai_server):
    openai_server.enqueue(hang(5.0), ok("late but fine"))
    exchange = make_client(openai_server, [], timeout=0.3).complete(PROMPT)
    assert outcomes(exchange) == ["timeout", "ok"]
    assert 0.25 <= exchange.attempts[0].seconds < 3.0
    assert exchange.completion.text == "late but fine"


def test_timeouts_have_their_own_smaller_budget(openai_server):
    openai_server.enqueue(hang(5.0), hang(5.0), hang(5.0))
    policy = RetryPolicy(max_attempts=6, timeout_attempts=2)
    exchange = make_client(openai_server, [], timeout=0.3, retry=policy).complete(PROMPT)
    assert outcomes(exchange) == ["timeout", "timeout"]
    assert isinstance(exchange.error, RequestTimeout)


def test_a_backend_bug_is_recorded_not_raised():
    class Broken:
        model = "broken"

        def complete(self, prompt):
            raise ZeroDivisionError("oops")

        def cache_key(self):
            return {"model": self.model}

    sleeps: list[float] = []
    exchange = Client(Broken(), sleep=sleeps.append).complete(PROMPT)
    assert isinstance(exchange.error, PermanentError) and "ZeroDivisionError" in exchange.attempts[0].detail
    assert sleeps == []


# ----------------------------------------------------------------------------- cache


def test_a_cached_answer_makes_zero_network_calls(openai_server, tmp_path):
    openai_server.enqueue(ok("first answer", usage=(900, 40)))
    client = make_client(openai_server, [], cache=ResponseCache(tmp_path / "c.sqlite"), prices=Recorder())
    first = client.complete(PROMPT)
    assert not first.cached and first.cost == pytest.approx(900e-6 + 160e-6)
    again = client.complete(PROMPT)
    assert openai_server.count == 1
    assert again.cached and again.completion == first.completion
    (attempt,) = again.attempts
    assert attempt.cached and attempt.outcome == "ok" and attempt.usage == Usage()
    assert again.cost == 0.0 and again.usage == Usage()
    # a new client on the same file (a second run) is just as quiet
    rerun = make_client(openai_server, [], cache=ResponseCache(tmp_path / "c.sqlite")).complete(PROMPT)
    assert rerun.cached and openai_server.count == 1


def test_failures_are_not_cached(openai_server, tmp_path):
    openai_server.enqueue(error(400), ok("now it works"))
    client = make_client(openai_server, [], cache=ResponseCache(tmp_path / "c.sqlite"))
    assert client.complete(PROMPT).error is not None
    assert client.complete(PROMPT).completion.text == "now it works"
    assert client.complete(PROMPT).cached and openai_server.count == 2


def test_skipping_the_cache_asks_again_and_replaces_the_answer(openai_server, tmp_path):
    openai_server.enqueue(ok("I'm sorry, I can't."), ok("Frame 1: ... 40%"))
    client = make_client(openai_server, [], cache=ResponseCache(tmp_path / "c.sqlite"))
    assert client.complete(PROMPT).completion.text == "I'm sorry, I can't."
    fresh = client.complete(PROMPT, use_cache=False)
    assert not fresh.cached and fresh.completion.text == "Frame 1: ... 40%"
    assert client.complete(PROMPT).completion.text == "Frame 1: ... 40%" and openai_server.count == 2


# ----------------------------------------------------------------------------- limits and cost


def test_limiter_is_asked_before_and_told_after_each_call(openai_server):
    openai_server.enqueue(error(500), ok("fine", usage=(321, 12)))
    limiter = Recorder()
    make_client(openai_server, [], limiter=limiter, estimate_tokens=lambda prompt: 123).complete(PROMPT)
    assert limiter.acquired == [123, 123]
    assert limiter.recorded == [Usage(321, 12)]
    assert limiter.backoffs == []  # only a 429 slows the limiter down


def test_default_token_estimate_counts_text_and_images(openai_server):
    limiter = Recorder()
    make_client(openai_server, [], limiter=limiter).complete(PROMPT)
    (estimate,) = limiter.acquired
    assert estimate > len(PROMPT.text) // 4  # the image counts too


@pytest.mark.parametrize("tpm", [None, 10_000])
def test_tokens_are_estimated_only_for_a_token_budget(openai_server, tpm):
    from gvl.ratelimit import RateLimiter

    estimated: list[Prompt] = []
    limiter = RateLimiter(rpm=600, tpm=tpm)
    make_client(openai_server, [], limiter=limiter, estimate_tokens=lambda p: estimated.append(p) or 50).complete(PROMPT)
    assert estimated == ([PROMPT] if tpm else [])


def test_cost_is_none_without_prices(openai_server):
    assert make_client(openai_server, []).complete(PROMPT).cost is None


# ----------------------------------------------------------------------------- many threads


def test_thirty_two_threads_share_one_client(openai_server, tmp_path):
    """Every thread gets the answer to its own prompt, through retries and a shared cache."""
    served = iter(range(10**6))
    lock = threading.Lock()

    def answer(request):
        with lock:
            n = next(served)
        if n % 5 == 4:
            return error(500, "flaky")
        return ok("echo " + " ".join(request.texts))

    openai_server.handler = answer
    client = make_client(openai_server, [], cache=ResponseCache(tmp_path / "c.sqlite"))
    prompts = [Prompt((TextPart(f"prompt {i % 32}"), ImagePart(jpeg()))) for i in range(96)]
    with ThreadPoolExecutor(32) as pool:
        exchanges = list(pool.map(client.complete, prompts))
    assert all(e.ok for e in exchanges)
    assert [e.completion.text for e in exchanges] == [f"echo prompt {i % 32}" for i in range(96)]
    assert len(client.cache) == 32
    assert sum(not e.cached for e in exchanges) >= 32


# ----------------------------------------------------------------------------- secrets


def test_the_api_key_reaches_no_cache_attempt_or_log(openai_server, tmp_path, caplog):
    caplog.set_level(logging.DEBUG)
    openai_server.enqueue(
        ok("answer one"),
        error(429, f"slow down, {KEY}", headers={"Retry-After": "0"}), ok("answer two"),
        error(401, f"Incorrect API key provided: {KEY}"),
    )
    client = make_client(openai_server, [], cache=ResponseCache(tmp_path / "cache" / "r.sqlite"))
    exchanges = [client.complete(Prompt((TextPart(f"request {i}"), ImagePart(jpeg())))) for i in range(3)]
    exchanges.append(client.complete(Prompt((TextPart("request 0"), ImagePart(jpeg())))))  # cached
    assert [e.ok for e in exchanges] == [True, True, False, True] and exchanges[-1].cached
    assert all(r.headers["authorization"] == f"Bearer {KEY}" for r in openai_server.requests)  # it was in use
    stored = b"".join(path.read_bytes() for path in (tmp_path / "cache").iterdir())
    assert b"answer one" in stored and KEY.encode() not in stored
    for exchange in exchanges:
        assert KEY not in repr(exchange)
        assert all(KEY not in a.detail for a in exchange.attempts)
    assert "[redacted]" in exchanges[2].attempts[0].detail
    assert KEY not in caplog.text and "retrying" in caplog.text


# ----------------------------------------------------------------------------- the policy itself


@given(
    failures=st.integers(1, 30),
    draw=st.floats(0, 1, exclude_max=True),
    base=st.floats(0, 10),
    cap=st.floats(0, 120),
    jitter=st.floats(0, 1),
)
def test_backoff_grows_exponentially_within_the_jitter_band(failures, draw, base, cap, jitter):
    policy = RetryPolicy(base_delay=base, max_delay=cap, jitter=jitter)
    nominal = min(base * 2.0 ** (failures - 1), cap)
    wait = policy.delay(failures, None, draw)
    assert nominal * (1 - jitter) - 1e-9 <= wait <= nominal * (1 + jitter) + 1e-9


@given(retry_after=st.floats(0, 10_000), draw=st.floats(0, 1, exclude_max=True))
def test_retry_after_is_obeyed_up_to_its_cap(retry_after, draw):
    policy = RetryPolicy(max_retry_after=300)
    assert policy.delay(3, retry_after, draw) == min(retry_after, 300)


def test_policy_rejects_nonsense():
    with pytest.raises(pydantic.ValidationError):
        RetryPolicy(max_attempts=0)
    with pytest.raises(pydantic.ValidationError):
        RetryPolicy(jitter=1.5)


def test_a_client_survives_pickling_for_worker_processes(openai_server, tmp_path):
    client = make_client(openai_server, [], cache=ResponseCache(tmp_path / "c.sqlite"), retry=RetryPolicy(max_attempts=2))
    first = client.complete(PROMPT)
    copy = pickle.loads(pickle.dumps(client))
    again = copy.complete(PROMPT)
    assert again.cached and again.completion == first.completion and copy.retry.max_attempts == 2
    assert copy.complete(Prompt((TextPart("new"),))).ok and openai_server.count == 2


# ----------------------------------------------------------------------------- scoring a continuation


def test_score_is_limited_retried_cached_and_priced_like_an_answer(openai_server, tmp_path):
    openai_server.enqueue(error(500), scored(-0.25, usage=(50, 1)), ok("an answer"), scored(-3.0))
    sleeps: list[float] = []
    recorder = Recorder()
    cache = ResponseCache(tmp_path / "c.sqlite")
    backend = ContinuationScorer("test-model", base_url=openai_server.base_url, api_key=KEY)
    client = Client(backend, cache=cache, sleep=sleeps.append, limiter=recorder, prices=recorder,
                    estimate_tokens=lambda prompt: 77)
    assert client.can_score
    first = client.score(PROMPT, "True")
    assert outcomes(first) == ["server_error", "ok"] and len(sleeps) == 1 and openai_server.count == 2
    assert first.completion.logprobs[0].logprob == -0.25 and first.usage == Usage(50, 1)
    assert first.cost == pytest.approx(50e-6 + 4e-6)
    assert recorder.acquired == [77, 77] and recorder.recorded == [Usage(50, 1)]
    again = client.score(PROMPT, "True")
    assert again.cached and again.completion == first.completion and openai_server.count == 2
    # the key TOPReward always used, so caches written before Client.score still answer
    assert cache.get(cache.key({**backend.cache_key(), "score_continuation": "True"}, PROMPT)) == first.completion
    assert client.complete(PROMPT).completion.text == "an answer"  # an answer is not a score
    assert client.score(PROMPT, "False").completion.logprobs[0].logprob == -3.0  # nor is another continuation
    assert openai_server.count == 4


def test_score_needs_a_backend_that_scores(openai_server):
    client = make_client(openai_server, [])
    assert not client.can_score
    with pytest.raises(InputError, match="cannot score"):
        client.score(PROMPT, "True")
    assert openai_server.count == 0
