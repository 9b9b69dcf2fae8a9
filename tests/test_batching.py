"""Batched generation for local models: concurrent single requests become one batch."""
from __future__ import annotations

import pickle
from concurrent.futures import ThreadPoolExecutor

import pytest

from tests.tiny_models import tiny_model  # noqa: F401  (also skips without torch/transformers)
from gvl.backends.batching import BatchedBackend
from gvl.backends.transformers import TransformersBackend
from gvl.types import ImagePart, Prompt, TextPart
from tests.wire_servers import grey_image


class CountingBatches:
    """The real backend, with a record of the batch sizes it was asked for."""

    def __init__(self, backend):
        self.backend, self.model, self.sizes = backend, backend.model, []

    def cache_key(self):
        return self.backend.cache_key()

    def complete_batch(self, prompts):
        self.sizes.append(len(prompts))
        return self.backend.complete_batch(prompts)


def prompts(n: int) -> list[Prompt]:
    return [Prompt((TextPart(f"Frame {i}: "), ImagePart(grey_image(20 * i + 10)), TextPart(" progress?")))
            for i in range(1, n + 1)]


def test_concurrent_requests_are_generated_together_with_the_same_answers(tiny_model):
    inner = TransformersBackend(str(tiny_model), device="cpu", max_new_tokens=5, batch_size=4, local_files_only=True)
    alone = [inner.complete(p) for p in prompts(4)]
    counting = CountingBatches(inner)
    batched = BatchedBackend(counting, batch_size=4, max_wait=2.0)
    with ThreadPoolExecutor(4) as pool:
        together = list(pool.map(batched.complete, prompts(4)))
    assert counting.sizes == [4]
    assert [c.text for c in together] == [c.text for c in alone]
    assert batched.cache_key() == inner.cache_key() and batched.model == inner.model


def test_errors_reach_every_waiting_caller_and_it_pickles(tiny_model):
    class Failing(CountingBatches):
        def complete_batch(self, prompts):
            raise RuntimeError("out of memory")

    inner = TransformersBackend(str(tiny_model), device="cpu", local_files_only=True)
    batched = BatchedBackend(Failing(inner), batch_size=2, max_wait=0.5)
    with ThreadPoolExecutor(2) as pool:
        futures = [pool.submit(batched.complete, p) for p in prompts(2)]
        for future in futures:
            with pytest.raises(RuntimeError, match="out of memory"):
                future.result()
    copy = pickle.loads(pickle.dumps(BatchedBackend(inner, batch_size=3)))
    assert copy.batch_size == 3 and copy.model == inner.model
