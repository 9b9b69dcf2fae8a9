"""A thread pool that keeps a bounded number of episodes in flight, pulling work lazily.

Model calls spend their time waiting on the network, so threads (not processes) keep an
API saturated; `concurrency` of them at once. Items are taken from the iterator only as
slots free up, so the queue never holds the dataset: memory is flat in its size.
"""
from __future__ import annotations

from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from typing import Callable, Iterable, Iterator, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def run_bounded(items: Iterable[T], work: Callable[[T], R], concurrency: int) -> Iterator[R]:
    """`work(item)` for every item, at most `concurrency` at a time; results as they finish.

    `work` should not raise (it records failures in its result); if it does, the error
    propagates here and the remaining items are not started.
    """
    source = iter(items)
    with ThreadPoolExecutor(max_workers=max(1, concurrency), thread_name_prefix="gvl-score") as pool:
        pending: set[Future] = set()

        def refill() -> None:
            for item in source:
                pending.add(pool.submit(work, item))
                if len(pending) >= concurrency:
                    return

        refill()
        while pending:
            done, rest = wait(pending, return_when=FIRST_COMPLETED)
            pending.clear()
            pending.update(rest)
            refill()  # before handing results over: the caller's journaling must not leave slots idle
            for future in done:
                yield future.result()
