"""What every VLM-backed estimator needs: a `Client` around whatever it was given."""
from __future__ import annotations

from gvl.cache import ResponseCache
from gvl.client import Client, RetryPolicy
from gvl.pricing import PriceTable
from gvl.types import Backend


def as_client(backend: Backend | Client, cache: ResponseCache | bool = True, retry: RetryPolicy | None = None) -> Client:
    """A ready `Client` is used as is; a bare backend gets the default cache, retries and prices."""
    if isinstance(backend, Client):
        return backend
    store = ResponseCache.default() if cache is True else (cache if isinstance(cache, ResponseCache) else None)
    return Client(backend, cache=store, retry=retry or RetryPolicy(), prices=PriceTable.load())
