"""Adaptive concurrency (AIMD) on a set clock, and the client holding a slot only while a request is out."""
from __future__ import annotations

import threading

import pytest

from gvl.backends.openai import OpenAIBackend
from gvl.client import Client, RetryPolicy
from gvl.concurrency import ConcurrencyLimit, signal_of
from gvl.errors import ConnectionFailure, PermanentError, RateLimitError, RequestTimeout, ServerError
from gvl.types import Prompt, TextPart
from tests.openai_server import drop, error, hang, ok, openai_server  # noqa: F401
from tests.test_client import PROMPT


class Clock:
    """Time that moves only when the test says so."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def finish(limit: ConcurrencyLimit, clock: Clock, latency: float, signal="ok") -> None:
    """One request through `limit` that takes `latency` seconds and ends with `signal`."""
    started = limit.acquire()
    clock.now += latency
    limit.release(started, signal)


def test_signals():
    assert signal_of(None) == "ok"
    assert signal_of(RequestTimeout("t")) == "timeout"  # overload, and the server may still be on it
    for overload in (ServerError("500"), ConnectionFailure("reset")):
        assert signal_of(overload) == "overload"
    assert signal_of(RateLimitError("429")) == "neutral"  # the rate limiter's business
    assert signal_of(PermanentError("401")) == "neutral"


def test_overload_halves_once_per_congestion_and_never_below_the_floor():
    clock = Clock()
    limit = ConcurrencyLimit(16, initial=16, clock=clock)
    early = [limit.acquire() for _ in range(3)]  # three requests out together
    clock.now = 1.0
    limit.release(early[0], "overload")
    assert limit.limit == 8
    limit.release(early[1], "overload")  # sent before the cut: the same congestion
    limit.release(early[2], "overload")
    assert limit.limit == 8 and limit.cuts == 1
    for _ in range(10):
        clock.now += 1.0
        finish(limit, clock, 0.5, "overload")  # each sent after the last cut
    assert limit.limit == 1 and limit.in_flight == 0


def test_after_a_cut_successes_grow_the_limit_by_one_per_limits_worth():
    clock = Clock()
    limit = ConcurrencyLimit(6, initial=4, clock=clock)
    finish(limit, clock, 1.0, "overload")  # ends slow start: 4 -> 2
    for _ in range(2):
        finish(limit, clock, 1.0)
    assert limit.limit == pytest.approx(2 + 1 / 2 + 1 / 2.5)
    for _ in range(100):
        finish(limit, clock, 1.0)
    assert limit.limit == 6  # capped at the configured concurrency


def test_neutral_endings_leave_the_limit_alone():
    clock = Clock()
    limit = ConcurrencyLimit(8, initial=4, clock=clock)
    finish(limit, clock, 1.0, "neutral")
    assert limit.limit == 4


def test_rising_latency_cuts_but_ordinary_spread_does_not():
    clock = Clock()
    limit = ConcurrencyLimit(32, initial=16, clock=clock)
    for latency in (1.0, 1.5, 2.0, 1.2):
        finish(limit, clock, latency)
    grown = limit.limit
    finish(limit, clock, 2.9)  # under 3x the fastest recent answer: answers differ in length
    assert limit.limit > grown and limit.cuts == 0
    before = limit.limit
    finish(limit, clock, 3.5)  # beyond it: queueing
    assert limit.cuts == 1 and limit.limit == before / 2


def test_a_timed_out_request_stays_out_until_the_server_is_past_it():
    """A server works on requests its client gave up on: a timeout keeps its slot until the server
    answers one sent after it (or another timeout passes), so its retry is not added on top."""
    clock = Clock()
    limit = ConcurrencyLimit(8, initial=4, timeout=10.0, clock=clock)
    lost, sent_with_it = limit.acquire(), limit.acquire()
    clock.now = 10.0
    limit.release(lost, "timeout")
    assert (limit.limit, limit.abandoned, limit.allowed) == (2, 1, 1)  # cut, and the lost one still counts
    limit.release(sent_with_it, "ok")  # sent at the same time: says nothing about the server being past it
    assert limit.abandoned == 1
    finish(limit, clock, 0.5)  # sent after it, answered: the server is past the lost request
    assert limit.abandoned == 0 and limit.allowed == 2
    later = limit.acquire()
    clock.now += 0.1
    limit.release(later, "timeout")
    clock.now += 9.9
    assert limit.abandoned == 1
    clock.now += 0.1  # a whole timeout after it was given up
    assert limit.abandoned == 0


def test_acquire_waits_for_a_free_slot():
    limit = ConcurrencyLimit(2, initial=2)
    held = [limit.acquire(), limit.acquire()]
    got = threading.Event()
    waiter = threading.Thread(target=lambda: (limit.acquire(), got.set()), daemon=True)
    waiter.start()
    assert not got.wait(0.2)  # the limit is reached
    limit.release(held[0], "ok")
    assert got.wait(5)
    waiter.join(5)
    assert limit.in_flight == 2


def test_bad_bounds_are_refused():
    with pytest.raises(ValueError, match="min_limit"):
        ConcurrencyLimit(2, min_limit=3)


def test_a_retry_waits_its_backoff_holding_no_slot(openai_server):
    """A timeout frees the slot and cuts the limit; the backoff is spent outside the limit."""
    openai_server.enqueue(hang(2.0), error(503), drop(), ok("fine"))
    limit = ConcurrencyLimit(4, initial=4)
    in_flight_while_waiting: list[int] = []

    def sleep(seconds: float) -> None:
        in_flight_while_waiting.append(limit.in_flight)

    backend = OpenAIBackend("test-model", base_url=openai_server.base_url, api_key="sk-x", timeout=0.3)
    client = Client(backend, concurrency=limit, sleep=sleep, retry=RetryPolicy(max_attempts=5))
    exchange = client.complete(PROMPT)
    assert [a.outcome for a in exchange.attempts] == ["timeout", "server_error", "connection_error", "ok"]
    assert in_flight_while_waiting == [0, 0, 0]
    assert limit.in_flight == 0
    assert limit.cuts == 3  # each failure was sent after the previous cut: 4 -> 2 -> 1 -> 1
    assert limit.limit == 2  # and the answer won one back


def test_retries_never_run_beside_the_request_they_repeat(openai_server):
    """Eight threads, every first attempt fails: no prompt is ever out twice at once, nor beyond the limit."""
    active: dict[str, int] = {}
    worst = {"per_prompt": 0, "total": 0}
    lock = threading.Lock()
    seen: dict[str, int] = {}

    def handler(request):
        name = request.texts[0]
        with lock:
            active[name] = active.get(name, 0) + 1
            seen[name] = seen.get(name, 0) + 1
            worst["per_prompt"] = max(worst["per_prompt"], active[name])
            worst["total"] = max(worst["total"], sum(active.values()))
            first = seen[name] == 1
        reply = error(500) if first else ok("fine")
        threading.Event().wait(0.05)
        with lock:
            active[name] -= 1
        return reply

    openai_server.handler = handler
    limit = ConcurrencyLimit(3)
    backend = OpenAIBackend("test-model", base_url=openai_server.base_url, api_key="sk-x", timeout=10)
    client = Client(backend, concurrency=limit, sleep=lambda s: None)
    prompts = [Prompt((TextPart(f"episode {i}"), PROMPT.parts[1])) for i in range(8)]
    results: list = [None] * 8
    threads = [threading.Thread(target=lambda i=i: results.__setitem__(i, client.complete(prompts[i])))
               for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert all(r is not None and r.ok for r in results)
    assert worst["per_prompt"] == 1
    assert worst["total"] <= 3
    assert all(n == 2 for n in seen.values())


@pytest.mark.parametrize("flags, expected", [((), 4), (("--fixed-concurrency",), None)])
def test_gvl_score_adapts_unless_told_not_to(flags, expected):
    import argparse

    from gvl.cli import score as command
    from gvl.settings import estimator_for

    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    args = parser.parse_args(["data", "-o", "run", "--model", "openai:m", "--base-url", "http://127.0.0.1:9/v1",
                              "--no-cache", "--concurrency", "8", *flags])
    settings = command.score_settings(args)
    limit = estimator_for(settings.estimator, settings.run, 0.5).client.concurrency  # a Ray actor's half
    assert (limit and limit.max_limit) == expected
    if limit is not None:
        assert limit.limit == 4  # and half the first burst (16): the run's burst is shared like its ceiling
    whole = estimator_for(settings.estimator, settings.run.model_copy(update={"concurrency": 64}), 0.5)
    assert (whole.client.concurrency and whole.client.concurrency.limit) == (8 if expected else None)


def simulate_overload(limit: ConcurrencyLimit, clock: Clock, *, episodes: int = 120, threads: int = 32,
                      capacity: int = 4, service: float = 0.5, timeout: float = 3.0,
                      signal: str = "timeout") -> tuple[float, float]:
    """A server answering `capacity` requests at a time, first come first served (abandoned ones too),
    and a client of `threads` episodes at a time giving each request up after `timeout` (telling the
    limit `signal`) and re-sending it after a 1 s backoff; events in time order on `clock`. Returns
    (wall, requests per episode)."""
    import heapq
    import itertools

    events: list = []
    order = itertools.count()
    busy, queued, waiting, todo = [0], [], [], list(range(episodes))
    sent, last = [0], [0.0]

    def at(t: float, kind: str, request: dict) -> None:
        heapq.heappush(events, (t, next(order), kind, request))

    def serve(request: dict) -> None:
        busy[0] += 1
        at(clock.now + service, "answered", request)

    def send(episode: int) -> None:
        if limit.in_flight >= limit.allowed:
            waiting.append(episode)
            return
        request = {"episode": episode, "started": limit.acquire(), "live": True}
        sent[0] += 1
        serve(request) if busy[0] < capacity else queued.append(request)
        at(clock.now + timeout, "timeout", request)

    def next_episode() -> None:
        if todo:
            send(todo.pop(0))

    def unblock() -> None:
        while waiting and limit.in_flight < limit.allowed:
            send(waiting.pop(0))

    for _ in range(threads):
        next_episode()
    while events:
        clock.now, _, kind, request = heapq.heappop(events)
        if kind == "answered":
            busy[0] -= 1
            if queued:
                serve(queued.pop(0))
        if not request["live"] and kind != "retry":
            continue
        if kind == "answered":
            request["live"] = False
            limit.release(request["started"], "ok")
            last[0] = clock.now
            next_episode()
        elif kind == "timeout":
            request["live"] = False
            limit.release(request["started"], signal)
            at(clock.now + 1.0, "retry", request)
        else:
            send(request["episode"])
        unblock()
    return last[0], sent[0] / episodes


def test_an_overloaded_server_gets_what_it_can_answer_and_no_resent_requests():
    """A capacity-4 server and 32 episodes at a time with a 3 s timeout: the old limit (the whole
    ceiling at once, no throughput bound) re-sends a third of the requests; slow start and the
    throughput bound send each episode once and finish as fast as fixed concurrency 4."""
    clock = Clock()
    old_wall, old_sent = simulate_overload(ConcurrencyLimit(32, initial=32, clock=clock), clock)
    clock = Clock()
    wall, sent = simulate_overload(ConcurrencyLimit(32, timeout=3.0, clock=clock), clock)
    best = 120 * 0.5 / 4  # the server's own floor, which fixed concurrency 4 reaches
    assert old_sent > 1.2 and old_wall > 1.2 * best
    assert sent <= 1.02 and wall <= 1.05 * best


def test_abandoned_requests_keep_retries_off_a_server_that_answers_one_at_a_time():
    """Capacity 1: 16 requests out at first, 10 cannot be answered within the timeout. Counting them
    as still out (as the server works through them) re-sends fewer and finishes sooner than freeing
    their slots at once."""
    clock = Clock()
    freed = simulate_overload(ConcurrencyLimit(32, timeout=3.0, clock=clock), clock, episodes=60, capacity=1,
                              signal="overload")
    clock = Clock()
    wall, sent = simulate_overload(ConcurrencyLimit(32, timeout=3.0, clock=clock), clock, episodes=60, capacity=1)
    assert sent < 0.85 * freed[1] and wall < 0.85 * freed[0], (wall, sent, freed)


def test_a_server_with_room_loses_nothing_to_slow_start():
    """No capacity limit: starting at 16, the limit reaches a ceiling of 32 within the first round
    trip, so 200 requests take the same 7 rounds as 32 at once."""
    clock = Clock()
    wall, sent = simulate_overload(ConcurrencyLimit(32, timeout=3.0, clock=clock), clock, episodes=200, capacity=10**6)
    assert sent == 1.0 and wall == pytest.approx(7 * 0.5)
    clock = Clock()  # a ceiling of 16 is the first burst itself: 250 requests in 16 rounds, as fixed 16
    wall, _ = simulate_overload(ConcurrencyLimit(16, timeout=3.0, clock=clock), clock, episodes=250, threads=16,
                                capacity=10**6)
    assert wall == pytest.approx(16 * 0.5)


def test_slow_start_doubles_per_round_trip_until_the_first_cut():
    clock = Clock()
    limit = ConcurrencyLimit(64, clock=clock)
    assert limit.limit == 16  # the first burst, whatever the ceiling above it
    assert ConcurrencyLimit(8, clock=clock).limit == 8  # a lower ceiling is sent whole
    for _ in range(16):
        finish(limit, clock, 1.0)
    assert limit.limit == 32  # one per answer
    finish(limit, clock, 1.0, "overload")
    assert limit.limit == 16
    finish(limit, clock, 1.0)
    assert limit.limit == pytest.approx(16 + 1 / 16)  # congestion avoidance from here


def test_the_throughput_bound_keeps_what_is_out_answerable_within_half_a_timeout():
    clock = Clock()
    limit = ConcurrencyLimit(64, initial=64, timeout=10.0, clock=clock)
    for _ in range(8):  # 8 answers in the first 4 s: 2 per second
        finish(limit, clock, 0.5)
    assert limit.allowed == int(8 / 4 * 10 * 0.5)
    clock.now += 20  # nothing answered within a timeout: too little seen to bound anything
    assert limit.allowed == 64
    limit.expect_timeout(None)
    assert limit.allowed == 64
