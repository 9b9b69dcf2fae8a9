"""The same scoring on a Ray cluster: one actor per worker, each a small thread pool.

Each actor opens the dataset itself (from `open_args`, so no frames travel through the
object store) and builds its own estimator (clients hold sockets and locks, which do not
pickle); the driver sends episode indices and gets rows back, journaling each as it
arrives, exactly as the local executor does. Threaded actors (`max_concurrency`) let one
worker keep several requests in flight. Requests/tokens-per-minute limits are split
evenly between the actors.
"""
from __future__ import annotations

import itertools
from typing import Any, Callable, Iterable, Iterator


def run_on_ray(indices: Iterable[int], open_args: dict[str, Any], make_work: Callable[..., Callable[[int], dict]],
               concurrency: int, address: str | None = None, workers: int | None = None) -> Iterator[dict]:
    """Rows for `indices`, computed by `make_work(open_args, share)(index)` on Ray actors.

    `make_work` must be picklable (a module-level function); `share` is the fraction of
    the rate limits each actor may use. Connects to `address` (or starts a local Ray).
    """
    import ray

    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    cpus = int(ray.cluster_resources().get("CPU", 1))
    count = max(1, min(workers or cpus, concurrency))
    per_actor = max(1, concurrency // count)

    @ray.remote(num_cpus=0.5, max_concurrency=per_actor)
    class Scorer:
        def __init__(self, open_args: dict, make_work: Callable, share: float):
            self.work = make_work(open_args, share)

        def score(self, index: int) -> dict:
            return self.work(index)

    actors = [Scorer.remote(open_args, make_work, 1.0 / count) for _ in range(count)]
    turn = itertools.cycle(actors)
    source = iter(indices)
    pending = []
    try:
        for index in itertools.islice(source, count * per_actor):
            pending.append(next(turn).score.remote(index))
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
            for index in itertools.islice(source, 1):
                pending.append(next(turn).score.remote(index))
    finally:
        for actor in actors:
            ray.kill(actor)
