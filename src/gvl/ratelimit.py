"""Client-side requests-per-minute and tokens-per-minute limits, slowing down on 429.

Providers meter each key per minute; 32 threads that each obey Retry-After still hit
the limit together again and again. One `RateLimiter` shared by every thread keeps the
whole batch under the limits instead: two token buckets (requests, tokens) refilled
continuously, and AIMD on top — a 429 halves the allowed rate and pauses everyone for
its Retry-After, each success wins a little of the rate back, so a run settles just
under what the provider really allows and recovers when it allows more.
"""
from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass
from typing import Callable

from gvl.types import Usage

_BURST_SECONDS = 10.0  # a bucket holds this many seconds of its rate: bursts, but not a minute's worth at once


@dataclass
class TokenBucket:
    """`rate` units per second, holding at most `capacity` (pure state; the limiter locks it)."""

    rate: float
    capacity: float
    level: float
    stamp: float

    def refill(self, now: float, factor: float = 1.0) -> None:
        self.level = min(self.capacity, self.level + (now - self.stamp) * self.rate * factor)
        self.stamp = now

    def wait_for(self, amount: float, factor: float = 1.0) -> float:
        """Seconds until `amount` is available (a request larger than the bucket waits for a full one)."""
        need = min(amount, self.capacity) - self.level
        return 0.0 if need <= 0 else need / (self.rate * factor)


def _bucket(per_minute: float | None, now: float) -> TokenBucket | None:
    if not per_minute:
        return None
    rate = per_minute / 60.0
    capacity = max(1.0, rate * _BURST_SECONDS)
    return TokenBucket(rate, capacity, capacity, now)


class RateLimiter:
    """The `gvl.client.Limiter` protocol: `acquire` before a request, `record` after, `backoff` on 429.

    `rpm`/`tpm` of None mean unlimited; a 429 then still pauses everyone (Retry-After,
    or a pause doubling from `min_pause` while 429s continue).
    """

    def __init__(self, rpm: float | None = None, tpm: float | None = None, *, min_factor: float = 0.05,
                 recovery: float = 0.05, min_pause: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        now = clock()
        self.requests = _bucket(rpm, now)
        self.tokens = _bucket(tpm, now)
        self.factor = 1.0
        self.min_factor, self.recovery, self.min_pause = min_factor, recovery, min_pause
        self._pause_until = 0.0
        self._pause = 0.0
        self._outstanding: collections.deque[int] = collections.deque()
        self._clock, self._sleep = clock, sleep
        self._lock = threading.Lock()

    @property
    def counts_tokens(self) -> bool:
        return self.tokens is not None

    def acquire(self, estimated_tokens: int) -> None:
        """Block until one request of about `estimated_tokens` fits the limits, then take it."""
        while True:
            with self._lock:
                now = self._clock()
                wait = max(0.0, self._pause_until - now)
                for bucket, amount in ((self.requests, 1.0), (self.tokens, float(estimated_tokens))):
                    if bucket is not None:
                        bucket.refill(now, self.factor)
                        wait = max(wait, bucket.wait_for(amount, self.factor))
                if wait <= 0:
                    if self.requests is not None:
                        self.requests.level -= 1.0
                    if self.tokens is not None:
                        self.tokens.level -= float(estimated_tokens)
                    self._outstanding.append(int(estimated_tokens))
                    return
            self._sleep(min(wait, 5.0))

    def record(self, usage: Usage) -> None:
        """A request succeeded: charge its real token count, and win back some rate."""
        with self._lock:
            estimate = self._outstanding.popleft() if self._outstanding else 0
            if self.tokens is not None:
                self.tokens.level -= usage.total_tokens - estimate
            self.factor = min(1.0, self.factor + self.recovery)
            self._pause = 0.0

    def backoff(self, retry_after: float | None) -> None:
        """The provider said 429: halve the rate and pause every thread."""
        with self._lock:
            if self._outstanding:
                self._outstanding.popleft()
            self.factor = max(self.min_factor, self.factor / 2.0)
            self._pause = retry_after if retry_after is not None else max(self.min_pause, self._pause * 2.0)
            self._pause_until = max(self._pause_until, self._clock() + self._pause)
