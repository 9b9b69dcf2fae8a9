"""A pipe that keeps the request slots full: episodes prepared ahead, a bounded number in flight.

Scoring an episode is CPU work (decoding, resizing, JPEG encoding) and then waiting on
the network. Done in one step per slot, the next episode is only opened after a slot's
answer arrives, and at 32 slots only half the requests are really out. So the two halves
run in two sets of threads: `workers` threads prepare episodes (PyAV and Pillow release
the GIL while they decode, resize and encode, so threads use every core; see the
throughput benchmark for threads against processes) into a queue, and `concurrency`
slot threads each take the next prepared episode, ask about it, hand the result over and
take the next one straight away. No hop through a dispatching thread sits between an
answer and the slot's next request: with one, every answer waited for the caller's
thread (journaling, under the GIL with 30-odd others) before its slot was refilled, ~50
ms a round trip at 32 slots. Items are taken from the iterator only against a ticket
(`concurrency + prefetch` of them, one returned as the caller takes each result), so
memory is flat in the dataset's size however slowly the caller takes them.
"""
from __future__ import annotations

import os
import queue
import threading
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator, TypeVar

T = TypeVar("T")
P = TypeVar("P")
R = TypeVar("R")


def default_workers() -> int:
    """Threads that prepare episodes: one per core this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


@dataclass(frozen=True)
class _Raised:
    """A callable's exception, carried to the caller's thread."""

    error: BaseException


_END = object()  # the iterator is exhausted / no item left for a slot / a slot thread has stopped


def run_pipelined(items: Iterable[T], prepare: Callable[[T], P], finish: Callable[[P], R], *, concurrency: int,
                  prefetch: int | None = None, workers: int | None = None) -> Iterator[R]:
    """`finish(prepare(item))` for every item; results as they finish.

    At most `concurrency` `finish` calls run at once, and at most `prefetch` (default:
    `concurrency`) items are taken beyond them (being prepared, or prepared and waiting
    for a slot), by `workers` threads (default: one per core). Neither callable should
    raise (they record failures in their results); if one does, the error propagates here
    and no further item is started. Closing the iterator early starts no further item and
    returns once the `finish` calls already running have ended.
    """
    concurrency = max(1, concurrency)
    prefetch = concurrency if prefetch is None else max(0, prefetch)
    workers = max(1, workers or default_workers())
    source = iter(items)
    tickets = threading.Semaphore(concurrency + prefetch)  # taken and not yet handed to the caller
    handoff = _InOrder()
    results: queue.SimpleQueue = queue.SimpleQueue()

    def prepare_items() -> None:
        try:
            while True:
                tickets.acquire()
                taken = handoff.take(source)
                if taken is None:
                    return
                number, item = taken
                handoff.put(number, prepare(item))
        except BaseException as exc:  # a failing iterator or `prepare`: the caller raises it
            results.put(_Raised(exc))  # before the stop, so it is ahead of the slots' ends
            handoff.stop()

    def ask() -> None:
        try:
            while (item := handoff.next()) is not _END:
                results.put(finish(item))
        except BaseException as exc:
            results.put(_Raised(exc))
            handoff.stop()
        finally:
            results.put(_END)

    threads = [threading.Thread(target=prepare_items, name=f"gvl-prepare-{i}", daemon=True) for i in range(workers)]
    threads += [threading.Thread(target=ask, name=f"gvl-ask-{i}", daemon=True) for i in range(concurrency)]
    for thread in threads:
        thread.start()
    try:
        asking = concurrency
        while asking:
            result = results.get()
            if result is _END:
                asking -= 1
            elif isinstance(result, _Raised):
                raise result.error
            else:
                tickets.release()
                yield result
    finally:
        handoff.stop()  # no further item is taken or asked; the slots asking finish first
        for _ in range(workers):
            tickets.release()  # a worker waiting for a ticket sees the stop and leaves
        for thread in threads:
            thread.join()


class _InOrder:
    """Prepared items handed to the slots in the order they were taken from the iterator.

    Preparing runs on several threads, so items finish out of order; a slot takes the
    oldest item taken, waiting for it if need be, so that episodes are asked (and, at
    concurrency 1, journaled) in the dataset's order.
    """

    def __init__(self):
        self._lock = threading.Condition()
        self._ready: dict[int, object] = {}
        self._taken = self._asked = 0
        self._exhausted = self._stopped = False

    def take(self, source: Iterator) -> tuple[int, object] | None:
        """The next item of `source` and its number, or None once it is exhausted or the pipe stopped."""
        with self._lock:
            if self._stopped or self._exhausted:
                return None
            item = next(source, _END)  # under the lock: one thread at a time reads the iterator
            if item is _END:
                self._exhausted = True
                self._lock.notify_all()  # slots waiting for items that will never come
                return None
            self._taken += 1
            return self._taken - 1, item

    def put(self, number: int, prepared: object) -> None:
        with self._lock:
            self._ready[number] = prepared
            if number == self._asked:
                self._lock.notify()

    def next(self) -> object:
        """The oldest prepared item (waiting for it), or `_END` when every item was asked or the pipe stopped."""
        with self._lock:
            while not self._stopped and self._asked not in self._ready \
                    and not (self._exhausted and self._asked == self._taken):
                self._lock.wait()
            if self._stopped or self._asked not in self._ready:
                self._lock.notify_all()  # every other waiting slot is done too
                return _END
            item = self._ready.pop(self._asked)
            self._asked += 1
            if self._asked in self._ready or (self._exhausted and self._asked == self._taken):
                self._lock.notify()  # the next one is there too (or nothing is left): wake another slot
            return item

    def stop(self) -> None:
        with self._lock:
            self._stopped = True
            self._lock.notify_all()
