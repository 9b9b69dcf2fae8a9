"""Episodes prepared in worker processes, for machines where threads cannot use every core.

Preparing an episode for a VLM (decoding 30 video frames, resizing, JPEG encoding) is CPU
work, and threads share one interpreter: about a quarter of it holds the GIL
(`benchmarks/lerobot_throughput.py`), so threads stop scaling past a few cores (on two,
threads and processes were about even, each ahead in some runs;
`gvl.scoring.process_preparer` picks). A `ProcessPreparer` keeps one process per core, each with the dataset opened and an
estimator built once (from `open_args` and settings, which pickle: no frames or clients
travel), and hands back prepared episodes: their JPEG bytes and the episode's identity.
It is called from the pipe's preparing threads (`gvl.runs.local`), which wait on it
without holding the GIL, so the pipe itself is unchanged.

If the pool breaks (a worker killed, or processes unavailable here), the episodes are
prepared in this process from then on: slower, never lost. As with any process pool
started by spawning, a script that calls `gvl.score_dataset` at its top level needs the
`if __name__ == "__main__":` guard.
"""
from __future__ import annotations

import logging
import multiprocessing
import threading
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable

log = logging.getLogger(__name__)

_WORK: Any = None  # this worker process's EpisodeWork


def _start_worker(open_args: dict[str, Any], make_estimator: Callable[[float], Any], context: Any) -> None:
    global _WORK
    from gvl.runs.score import EpisodeWork
    from gvl.sources.datasets import reopen_dataset

    _WORK = EpisodeWork(reopen_dataset(open_args), make_estimator(1.0), context)


def _prepare(index: int) -> Any:
    return _WORK.prepare(index)


class ProcessPreparer:
    """`prepare(index)` computed in one of `workers` processes; falls back to `local` if the pool breaks."""

    def __init__(self, workers: int, open_args: dict[str, Any], make_estimator: Callable[[float], Any], context: Any,
                 local: Callable[[int], Any]):
        self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_start_worker, initargs=(open_args, make_estimator, context))
        self._local = local
        self._broken = threading.Event()

    def __call__(self, index: int) -> Any:
        if not self._broken.is_set():
            try:
                return self._pool.submit(_prepare, index).result()
            except BrokenProcessPool as exc:
                if not self._broken.is_set():
                    self._broken.set()
                    log.warning("preparing episodes in worker processes failed (%s); preparing them in this "
                                "process from now on", exc)
        return self._local(index)

    @property
    def fell_back(self) -> bool:
        """Whether the pool broke and episodes have since been prepared in this process."""
        return self._broken.is_set()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "ProcessPreparer":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
