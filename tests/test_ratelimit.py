"""Rate limits on a simulated clock: requests and tokens per minute, AIMD slow-down on 429."""
from __future__ import annotations

import threading
import time

import pytest

from gvl.ratelimit import RateLimiter
from gvl.types import Usage


class FakeClock:
    """Time that moves only when someone sleeps: limits are checked exactly, without waiting."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


def limiter(clock, **options) -> RateLimiter:
    return RateLimiter(clock=clock, sleep=clock.sleep, **options)


def test_requests_per_minute_hold_after_the_burst():
    clock = FakeClock()
    lim = limiter(clock, rpm=60)  # 1/s, a burst of 10
    for _ in range(70):
        lim.acquire(0)
        lim.record(Usage())
    # 10 at once, then one a second: 60 more take 60 s
    assert clock.now == pytest.approx(60, abs=0.01)


def test_tokens_per_minute_charge_the_real_usage():
    def time_for(real: Usage) -> float:
        clock = FakeClock()
        lim = limiter(clock, tpm=6000)  # 100 tokens/s, bucket of 1000
        for _ in range(10):
            lim.acquire(100)
            lim.record(real)
        lim.acquire(100)
        return clock.now

    assert time_for(Usage(80, 20)) == pytest.approx(1.0, abs=0.01)  # 1100 tokens: the burst and 1 s
    assert time_for(Usage(150, 50)) == pytest.approx(11.0, abs=0.01)  # twice the estimate: 2100 tokens


def test_429_halves_the_rate_and_pauses_then_recovers():
    clock = FakeClock()
    lim = limiter(clock, rpm=600, recovery=0.25)  # 10/s
    for _ in range(100):  # drain the burst
        lim.acquire(0)
        lim.record(Usage())
    lim.acquire(0)
    lim.backoff(retry_after=3.0)
    assert lim.factor == 0.5
    before = clock.now
    lim.acquire(0)
    assert clock.now >= before + 3.0  # everyone waits out Retry-After
    lim.record(Usage())
    lim.record(Usage())
    assert lim.factor == 1.0  # and the rate comes back with successes


def test_without_limits_only_429_pauses():
    clock = FakeClock()
    lim = limiter(clock)
    for _ in range(1000):
        lim.acquire(10_000)
    assert clock.now == 0.0
    lim.backoff(None)
    lim.backoff(None)
    lim.acquire(1)
    assert clock.now == pytest.approx(2.0)  # the pause doubles while 429s continue


def test_threads_share_one_limit():
    lim = RateLimiter(rpm=600)  # real clock: burst of 100, then 10/s
    started = time.monotonic()

    def worker():
        for _ in range(11):
            lim.acquire(0)

    threads = [threading.Thread(target=worker) for _ in range(10)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    # 110 requests: 100 from the burst, 10 more need about a second
    assert 0.8 < time.monotonic() - started < 3.0
