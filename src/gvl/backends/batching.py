"""Many threads' single requests, generated together: batched inference for local models.

`gvl score` runs episodes in threads and every estimator asks for one completion at a
time, which suits an API. A local model on a GPU is fastest generating for many prompts
at once. `BatchedBackend` sits between the two: it gathers the requests that arrive
within `max_wait` seconds, up to `batch_size`, into one `complete_batch` call, so the
estimators, the client (retries, cache) and the executors stay as they are.
"""
from __future__ import annotations

import queue
import threading
import time
from concurrent.futures import Future
from typing import Any, Mapping

from gvl.types import Completion, Prompt


class BatchedBackend:
    """A backend with `complete_batch` (e.g. `TransformersBackend`), serving single requests in batches."""

    def __init__(self, backend: Any, batch_size: int, max_wait: float = 0.05):
        self.backend = backend
        self.model = backend.model
        self.batch_size = batch_size
        self.max_wait = max_wait
        self._requests: queue.Queue[tuple[Prompt, Future]] = queue.Queue()
        self._worker: threading.Thread | None = None
        self._lock = threading.Lock()

    def __reduce__(self):
        """Ray workers rebuild it around their own copy of the backend (threads cannot be pickled)."""
        return (type(self), (self.backend, self.batch_size, self.max_wait))

    def __getattr__(self, name: str) -> Any:  # score_continuation, load, ...: the backend's own
        if name == "backend":
            raise AttributeError(name)
        return getattr(self.backend, name)

    def cache_key(self) -> Mapping[str, Any]:
        return self.backend.cache_key()  # batching changes how answers are computed, not what they are

    def complete(self, prompt: Prompt) -> Completion:
        answer: Future = Future()
        self._requests.put((prompt, answer))
        with self._lock:
            if self._worker is None:
                self._worker = threading.Thread(target=self._serve, name="gvl-batcher", daemon=True)
                self._worker.start()
        return answer.result()

    def _serve(self) -> None:
        while True:
            batch = [self._requests.get()]
            deadline = time.monotonic() + self.max_wait
            while len(batch) < self.batch_size:
                try:
                    batch.append(self._requests.get(timeout=max(0.0, deadline - time.monotonic())))
                except queue.Empty:
                    break
            try:
                completions = self.backend.complete_batch([prompt for prompt, _ in batch])
                if len(completions) != len(batch):  # a caller left without an answer would wait for ever
                    raise RuntimeError(f"complete_batch gave {len(completions)} answers for {len(batch)} prompts")
            except BaseException as exc:  # every waiting caller gets the error, as its own call would
                for _, answer in batch:
                    answer.set_exception(exc)
                continue
            for (_, answer), completion in zip(batch, completions):
                answer.set_result(completion)
