"""Everything around a model call, written once for every backend: cache, retries, limits, cost.

Backends are thin transports that raise `gvl.errors`; this layer decides what to do about
a failure, so every API is retried, throttled and priced alike. `Client.complete` never
raises for a transport failure: it returns an `Exchange` that records every attempt, so
one bad episode never stops a batch of thousands and every result says what happened.
Its two verbs, `complete` (generate an answer) and `score` (log-probabilities of a given
answer, for backends that can), share that one path.
"""
from __future__ import annotations

import logging
import random
import sqlite3
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol

import pydantic

from gvl.cache import ResponseCache
from gvl.concurrency import ConcurrencyLimit, signal_of
from gvl.errors import BackendError, InputError, PermanentError, RateLimitError, RequestTimeout, TransientError
from gvl.redaction import redact_text
from gvl.tokens import estimate_input_tokens
from gvl.types import Attempt, Backend, Completion, Prompt, Usage

log = logging.getLogger(__name__)

_MAX_DETAIL = 200


class RetryPolicy(pydantic.BaseModel):
    """When to try again after a transient failure, and how long to wait first.

    Waits grow as `base_delay * 2**(n-1)` up to `max_delay`, each spread by +-`jitter`
    (a fraction) so that 32 threads hit by the same 429 do not come back in lockstep. A
    server's Retry-After is obeyed as given (up to `max_retry_after`). Timeouts get their
    own, smaller budget (`timeout_attempts`) because each one already cost a full timeout.
    """

    model_config = pydantic.ConfigDict(frozen=True, extra="forbid")

    max_attempts: int = pydantic.Field(6, ge=1)
    base_delay: float = pydantic.Field(1.0, ge=0)
    max_delay: float = pydantic.Field(60.0, ge=0)
    jitter: float = pydantic.Field(0.5, ge=0, le=1)
    timeout_attempts: int = pydantic.Field(3, ge=1)
    max_retry_after: float = pydantic.Field(300.0, ge=0)

    def delay(self, failures: int, retry_after: float | None = None, draw: float = 0.5) -> float:
        """Seconds to wait after the `failures`-th failure; `draw` is a uniform sample in [0, 1)."""
        if retry_after is not None:
            return min(max(retry_after, 0.0), self.max_retry_after)
        backoff = min(self.base_delay * 2.0 ** (failures - 1), self.max_delay)
        return backoff * (1.0 + self.jitter * (2.0 * draw - 1.0))


class Limiter(Protocol):
    """Client-side requests/tokens per minute (gvl.ratelimit); the client only calls it."""

    counts_tokens: bool  # whether `acquire` needs the token estimate (a tokens-per-minute budget)

    def acquire(self, estimated_tokens: int) -> None: ...

    def record(self, usage: Usage) -> None: ...

    def backoff(self, retry_after: float | None) -> None: ...


class Prices(Protocol):
    """Per-model prices (gvl.pricing); `None` when the model's price is unknown."""

    def cost(self, model: str, usage: Usage) -> float | None: ...


@dataclass(frozen=True)
class Exchange:
    """The outcome of one `Client.complete` or `Client.score`: an answer, or the error that ended the tries.

    `attempts` and `cost` describe what this call spent: a cached answer is one attempt
    with `cached=True`, no tokens and no cost (the completion keeps its original usage).
    """

    completion: Completion | None
    attempts: tuple[Attempt, ...]
    error: BackendError | None
    cached: bool
    cost: float | None

    @property
    def ok(self) -> bool:
        return self.completion is not None

    @property
    def usage(self) -> Usage:
        """Tokens spent by this call's attempts."""
        return sum((a.usage for a in self.attempts), Usage())


class Client:
    """A backend with a response cache, retries, an optional rate limiter and prices.

    With `concurrency` (a `gvl.concurrency.ConcurrencyLimit` shared by every thread),
    each attempt holds one of its slots only while its request is out: a retry waits
    its backoff holding none, and is sent only after the attempt it repeats has ended
    (a timed-out one still counts against the limit while the server works on it).
    Thread-safe: it keeps no per-call state, so one client serves many threads at once.
    `sleep` is injectable so tests (and simulations) need not wait out real backoffs.
    """

    def __init__(
        self,
        backend: Backend,
        *,
        cache: ResponseCache | None = None,
        retry: RetryPolicy = RetryPolicy(),
        limiter: Limiter | None = None,
        concurrency: ConcurrencyLimit | None = None,
        prices: Prices | None = None,
        sleep: Callable[[float], None] = time.sleep,
        estimate_tokens: Callable[[Prompt], int] | None = None,
    ):
        self.backend = backend
        self.cache = cache
        self.retry = retry
        self.limiter = limiter
        self.concurrency = concurrency
        if concurrency is not None:  # its throughput bound keeps what is out answerable within this timeout
            concurrency.expect_timeout(getattr(backend, "timeout", None))
        self.prices = prices
        self._sleep = sleep
        self.estimate_tokens = estimate_tokens
        self._random = random.Random()

    def complete(self, prompt: Prompt, use_cache: bool = True) -> Exchange:
        """The answer to `prompt`, from the cache or the backend.

        `use_cache=False` skips looking up a cached answer (to re-ask after a bad one) but
        still stores the fresh answer, replacing the old one.
        """
        return self._exchange(prompt, self.backend.cache_key(), self.backend.complete, use_cache)

    @property
    def can_score(self) -> bool:
        """Whether the backend scores a given continuation exactly (a local model's forward pass)."""
        return callable(getattr(self.backend, "score_continuation", None))

    def score(self, prompt: Prompt, continuation: str, use_cache: bool = True) -> Exchange:
        """`continuation` scored as the start of the answer to `prompt`: a `Completion` whose
        `logprobs` are the continuation's tokens (their sum is log P(continuation | prompt)).

        The same path as `complete`: cached (under the request plus the continuation),
        throttled, retried and priced. Only for backends that `can_score`.
        """
        if not self.can_score:
            raise InputError(f"backend {type(self.backend).__name__} ({self.backend.model}) cannot score a continuation")
        key = {**self.backend.cache_key(), "score_continuation": continuation}
        return self._exchange(prompt, key, lambda p: self.backend.score_continuation(p, continuation), use_cache)

    def _exchange(self, prompt: Prompt, request: Mapping[str, Any], send: Callable[[Prompt], Completion],
                  use_cache: bool) -> Exchange:
        """`send(prompt)` behind the cache (keyed by `request` and the prompt), the limiter and retries."""
        key = self.cache.key(request, prompt) if self.cache is not None else None
        if key is not None and use_cache:
            hit = self._cached(key)
            if hit is not None:
                return hit
        attempts: list[Attempt] = []
        error: BackendError | None = None
        timeouts = 0
        for number in range(1, self.retry.max_attempts + 1):
            completion, error, seconds = self._call(prompt, send)
            if completion is not None:
                attempts.append(Attempt(number, "ok", "", False, seconds, completion.usage))
                self._store(key, completion)
                return Exchange(completion, tuple(attempts), None, False, self._cost(completion.usage))
            attempts.append(Attempt(number, error.outcome, _detail(error), False, seconds))
            timeouts += isinstance(error, RequestTimeout)
            if not isinstance(error, TransientError) or timeouts >= self.retry.timeout_attempts:
                break
            retry_after = None if error.retry_after is None else min(error.retry_after, self.retry.max_retry_after)
            if isinstance(error, RateLimitError) and self.limiter is not None:
                self.limiter.backoff(retry_after)  # capped as our own wait is, or one huge value stalls the run
            if number < self.retry.max_attempts:
                wait = self.retry.delay(number, retry_after, self._random.random())
                log.info("%s: attempt %d failed (%s); retrying in %.1f s", self.backend.model, number, error.outcome, wait)
                self._sleep(wait)
        log.warning("%s: gave up after %d attempt(s): %s", self.backend.model, len(attempts), _detail(error))
        return Exchange(None, tuple(attempts), error, False, self._cost(Usage()))

    def _call(self, prompt: Prompt, send: Callable[[Prompt], Completion]) -> tuple[Completion | None, BackendError | None, float]:
        if self.limiter is not None:
            # Estimating reads every image's header (~1 ms for 8 images): only for a token budget.
            self.limiter.acquire(self._estimated_tokens(prompt) if self.limiter.counts_tokens else 0)
        slot = self.concurrency.acquire() if self.concurrency is not None else None
        start = time.monotonic()
        completion, error = self._send(prompt, send)
        seconds = time.monotonic() - start
        if slot is not None:
            self.concurrency.release(slot, signal_of(error))
        if completion is not None and self.limiter is not None:
            self.limiter.record(completion.usage)
        return completion, error, seconds

    def _send(self, prompt: Prompt, send: Callable[[Prompt], Completion]) -> tuple[Completion | None, BackendError | None]:
        try:
            return send(prompt), None
        except BackendError as exc:
            return None, exc
        except Exception as exc:  # a bug must not stop the batch; it is recorded, not retried
            log.exception("%s: unexpected error while asking the model", self.backend.model)
            return None, PermanentError(f"{type(exc).__name__}: {exc}")

    def _estimated_tokens(self, prompt: Prompt) -> int:
        if self.estimate_tokens is not None:
            return self.estimate_tokens(prompt)
        return estimate_input_tokens(prompt, self.backend.model)

    def _cached(self, key: str) -> Exchange | None:
        start = time.monotonic()
        try:
            completion = self.cache.get(key)
        except (sqlite3.Error, ValueError, KeyError, TypeError) as exc:
            log.warning("response cache %s unreadable for one entry (%s); asking the model", self.cache.path, exc)
            return None
        if completion is None:
            return None
        attempt = Attempt(1, "ok", "cached", True, time.monotonic() - start)
        return Exchange(completion, (attempt,), None, True, self._cost(Usage()))

    def _store(self, key: str | None, completion: Completion) -> None:
        if key is None:
            return
        try:
            self.cache.put(key, completion)
        except sqlite3.Error as exc:  # a full disk must not lose the answer we just paid for
            log.warning("could not write response cache %s: %s", self.cache.path, exc)

    def _cost(self, usage: Usage) -> float | None:
        return None if self.prices is None else self.prices.cost(self.backend.model, usage)


def _detail(error: BackendError | None) -> str:
    return "" if error is None else redact_text(str(error))[:_MAX_DETAIL]
