"""How many requests may be in flight at once, found against the server's signals (AIMD).

A fixed concurrency is wrong for a server whose capacity is unknown: against one slow
GPU, 32 requests queue behind each other, time out, are re-sent while the server still
works on the first ones, and nothing ever finishes. `ConcurrencyLimit` caps the requests
in flight by a limit that

- starts at `initial` (default: `FIRST_BURST`, 16, or the ceiling if lower — a fixed first
  burst, as TCP's initial window is fixed, so a higher ceiling never means a bigger blind
  burst) and grows by one per answer — doubling per round trip, TCP's slow start — until
  the first sign of overload, so a first burst of 32 never lands on a server that can work
  on four;
- halves on a sign of overload — a timeout, a 5xx, a dropped connection, or an answer
  that took more than `latency_tolerance` times the fastest recent one — and from then
  grows by one request per limit's worth of answers (TCP's congestion avoidance);
- never lets more requests out than the server answered in the last `timeout` seconds,
  scaled to half a timeout (Little's law: in flight = throughput x time in the system),
  so those in flight are answered within half the timeout even when the queue builds
  faster than the latency signal can tell;
- counts a request the client gave up on (a timeout) as still out — a server need not
  learn that its client left, and works through the abandoned requests before the ones
  sent next — until the server answers a request sent after it, or another timeout has
  passed. Without this, a burst of timeouts freed as many slots at once and their
  retries queued behind the abandoned work (in the overload simulation against a server
  that answers one at a time: 1.70 requests per episode, with it 1.38).

Why AIMD and not a latency-gradient limiter (Netflix's concurrency-limits, TCP Vegas):
those read every rise of latency over its minimum as queueing and trim the limit for it,
but a VLM's answer time varies several-fold on an idle server (answers differ in length),
so they would throttle a healthy server. AIMD acts on clear signals only; its latency
signal needs a multiple of the fastest recent answer, which queueing reaches and answer
length rarely does, and the throughput bound uses the timeout the client would act on
anyway. Against a server with room to spare, slow start from 16 reaches a ceiling of 32
within the first round trip (each answer lets two more out); what it costs is that first
round trip carrying 16, not 32 (see the throughput benchmark).

Only overload cuts once per episode of overload: a failure of a request sent before the
last cut is the same congestion, already answered (as TCP cuts once per window).
"""
from __future__ import annotations

import collections
import math
import threading
import time
from typing import Callable, Literal

from gvl.errors import BackendError, ConnectionFailure, RequestTimeout, ServerError

# Requests sent before any answer: 16 x 0.5 s of work is answered within a 3 s timeout by a server
# that works on four at a time (the overload benchmark); twice that is not.
FIRST_BURST = 16

# What an attempt's end says about the server's load.
Signal = Literal["ok", "timeout", "overload", "neutral"]
_OVERLOAD = (ServerError, ConnectionFailure)


def signal_of(error: BackendError | None) -> Signal:
    """`ok` for an answer; `timeout` (the server may still be working on it) and `overload`
    (5xx, dropped connections) are signs of overload; others say nothing.

    A 429 is neutral here: it is about the request rate, which `gvl.ratelimit` handles.
    """
    if error is None:
        return "ok"
    if isinstance(error, RequestTimeout):
        return "timeout"
    return "overload" if isinstance(error, _OVERLOAD) else "neutral"


class ConcurrencyLimit:
    """A limit on requests in flight, between `min_limit` and `max_limit`, adapted by AIMD.

    Thread-safe. `acquire` blocks while `allowed` requests are out (abandoned ones
    included) and returns the slot's start time; `release(started, signal)` frees the slot
    and adapts the limit. `timeout` (or `expect_timeout`, which the `Client` calls with its
    backend's) enables the throughput bound and the abandoned requests' accounting.
    `clock` is injectable so tests can set latencies exactly.
    """

    def __init__(self, max_limit: int, *, initial: int | None = None, min_limit: int = 1, decrease: float = 0.5,
                 latency_tolerance: float = 3.0, window: int = 32, min_samples: int = 4,
                 timeout: float | None = None, clock: Callable[[], float] = time.monotonic):
        if not 1 <= min_limit <= max_limit:
            raise ValueError(f"need 1 <= min_limit <= max_limit, got {min_limit} and {max_limit}")
        self.max_limit, self.min_limit = max_limit, min_limit
        start = initial if initial is not None else min(FIRST_BURST, max_limit)
        self.limit = float(min(max_limit, max(min_limit, start)))
        self.decrease, self.latency_tolerance, self.min_samples = decrease, latency_tolerance, min_samples
        self.timeout = timeout
        self.in_flight = 0
        self.cuts = 0
        self._latencies: collections.deque[float] = collections.deque(maxlen=window)
        self._answered: collections.deque[float] = collections.deque()  # when each recent answer arrived
        self._first_sent: float | None = None
        self._abandoned: list[tuple[float, float]] = []  # (sent, given up) of timed-out requests
        self._last_cut = -math.inf
        self._clock = clock
        self._changed = threading.Condition()

    def expect_timeout(self, timeout: float | None) -> None:
        """The seconds after which the client gives a request up (None: never), for the throughput bound."""
        with self._changed:
            self.timeout = timeout

    @property
    def allowed(self) -> int:
        """Requests that may be out now (abandoned ones count as out): the AIMD limit, within
        what the server answers in half a timeout."""
        with self._changed:
            now = self._clock()
            return max(self.min_limit, min(int(self.limit), self._throughput_bound(now)) - self._still_abandoned(now))

    @property
    def abandoned(self) -> int:
        """Timed-out requests the server is taken to be still working on."""
        with self._changed:
            return self._still_abandoned(self._clock())

    def _still_abandoned(self, now: float) -> int:
        """Abandoned requests the server has not visibly passed; another whole timeout after one was
        given up, it is taken to be done (or dropped)."""
        if self.timeout is None:
            self._abandoned.clear()  # no timeout: nothing is ever given up on
        else:
            self._abandoned = [(sent, left) for sent, left in self._abandoned if now - left < self.timeout]
        return len(self._abandoned)

    def _throughput_bound(self, now: float) -> int:
        if self.timeout is None or self._first_sent is None:
            return self.max_limit
        while self._answered and self._answered[0] < now - self.timeout:
            self._answered.popleft()
        span = min(self.timeout, now - self._first_sent)
        if len(self._answered) < self.min_samples or span <= 0:
            return self.max_limit  # too little seen to bound anything
        return int(len(self._answered) / span * self.timeout * 0.5)

    def acquire(self) -> float:
        """Wait for a free slot and take it; returns the start time to hand to `release`."""
        with self._changed:
            while self.in_flight >= self.allowed:
                # abandoned requests also leave with time: look again then, not only on a release
                now = self._clock()
                expiry = min((left for _, left in self._abandoned), default=None)
                self._changed.wait(None if expiry is None else max(0.01, expiry + self.timeout - now))
            self.in_flight += 1
            now = self._clock()
            if self._first_sent is None:
                self._first_sent = now
            return now

    def release(self, started: float, signal: Signal) -> None:
        """Free the slot taken at `started`; `signal` says how its request ended."""
        with self._changed:
            self.in_flight -= 1
            now = self._clock()
            if signal == "ok":
                latency = now - started
                slow = len(self._latencies) >= self.min_samples and latency > self.latency_tolerance * min(self._latencies)
                self._latencies.append(latency)
                if self.timeout is not None:
                    self._answered.append(now)
                # the server answered a request sent after these: it is past them
                self._abandoned = [(sent, left) for sent, left in self._abandoned if sent >= started]
                if slow:
                    self._cut(started, now)
                else:
                    slow_start = self.cuts == 0  # until the first cut
                    self.limit = min(float(self.max_limit), self.limit + (1.0 if slow_start else 1.0 / self.limit))
            elif signal in ("overload", "timeout"):
                self._cut(started, now)
                if signal == "timeout" and self.timeout is not None:
                    self._abandoned.append((started, now))
            self._changed.notify_all()

    def _cut(self, started: float, now: float) -> None:
        if started <= self._last_cut:
            return  # sent under the old limit: the same congestion, already answered
        self.limit = max(float(self.min_limit), self.limit * self.decrease)
        self._last_cut = now
        self.cuts += 1
