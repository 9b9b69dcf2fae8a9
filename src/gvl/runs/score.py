"""Batch scoring: every selected episode of a dataset through an estimator into a run directory.

The driver walks the episode indices not yet journaled, hands them to an executor
(threads here, or Ray actors) with a bounded number in flight, and journals each row
the moment it returns. Work units never raise: a bad file, a refusal or an exhausted
retry budget becomes a row with its status and message, and the batch goes on.
"""
from __future__ import annotations

import contextlib
import functools
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Literal

from gvl.errors import AccessDenied
from gvl.runs.context import ContextExamples, ContextPlan
from gvl.runs.local import default_workers, run_pipelined
from gvl.runs.score_target import ScoreTarget
from gvl.runs.rows import EpisodeRow
from gvl.runs.store import RunStore
from gvl.sources.datasets import reopen_dataset
from gvl.sources.episodes import EpisodeDataset
from gvl.types import Estimator, Trajectory

# An estimator for a worker allowed `share` (0-1] of the run's rate limits.
EstimatorFactory = Callable[[float], Estimator]


class _NoFrames:
    """Stands in for an episode whose frames could not even be opened."""

    def __len__(self) -> int:
        return 0

    def read(self, indices):
        return []


@dataclass(frozen=True)
class _Opened:
    """An episode opened (and, for estimators that can, prepared), waiting for a request slot."""

    trajectory: Trajectory
    prepared: Any  # the estimator's `Prepared`, or None: `predict` does it all in the slot
    started: float
    examples: tuple[Trajectory, ...] = ()  # for `predict` (a prepared episode holds its own)


class EpisodeWork:
    """Score one episode by index in two steps, `prepare` (CPU) and `finish` (the model); always a row, never raises.

    An estimator with `prepare`/`answer` (every VLM estimator) has its frames decoded and
    encoded in `prepare`, ahead of the request slots; any other is run whole in `finish`.
    With a `context` plan, each episode is shown its in-context examples from the dataset.
    """

    def __init__(self, dataset: EpisodeDataset, estimator: Estimator, context: ContextPlan | None = None):
        self.dataset = dataset
        self.estimator = estimator
        self.context = ContextExamples(dataset, context) if context is not None else None

    def __call__(self, index: int) -> EpisodeRow:
        return self.finish(self.prepare(index))

    def prepare(self, index: int) -> _Opened | EpisodeRow:
        """The opened (and prepared) episode, or its error row."""
        start = time.monotonic()
        try:
            trajectory = self.dataset.episode(index)
        except Exception as exc:  # unreadable metadata or a missing file: recorded, the batch goes on
            return self._error(self._unopened(index), exc, start)
        prepare = getattr(self.estimator, "prepare", None)
        try:
            examples = tuple(self.context.for_trajectory(trajectory)) if self.context is not None else ()
            if prepare is None:
                return _Opened(trajectory, None, start, examples)
            return _Opened(trajectory, prepare(trajectory, examples), start)
        except Exception as exc:  # a decoder or estimator bug on one episode must not stop thousands
            return self._error(trajectory, exc, start)

    def finish(self, opened: _Opened | EpisodeRow) -> EpisodeRow:
        """The episode's row: the model asked about a prepared episode (or the error row passed on)."""
        if isinstance(opened, EpisodeRow):
            return opened
        try:
            if opened.prepared is not None:
                prediction = self.estimator.answer(opened.prepared)
            else:
                prediction = self.estimator.predict(opened.trajectory, opened.examples)
            return EpisodeRow.from_prediction(opened.trajectory, prediction, time.monotonic() - opened.started)
        except Exception as exc:  # a decoder or estimator bug on one episode must not stop thousands
            return self._error(opened.trajectory, exc, opened.started)

    def _error(self, trajectory: Trajectory, exc: Exception, start: float) -> EpisodeRow:
        return EpisodeRow.failure(trajectory, f"{type(exc).__name__}: {exc}", self.estimator.name,
                                  getattr(self.estimator, "model", None), time.monotonic() - start)

    def _unopened(self, index: int) -> Trajectory:
        """An episode that could not be opened, with what its dataset knows of it (a manifest row's
        own id, dataset and task), so its error row joins back to the source."""
        try:
            known = self.dataset.identity(index)
            return Trajectory(id=known["id"], frames=_NoFrames(), task=known["task"], metadata=known["metadata"])
        except Exception:  # the identity itself is unreadable: the dataset's name and the index still name it
            known = EpisodeDataset.identity(self.dataset, index)
            return Trajectory(id=known["id"], frames=_NoFrames(), metadata=known["metadata"])


def access_refusal(row: EpisodeRow) -> str | None:
    """The provider's message when `row` ended on a refused key, account or model (see `AccessDenied`)."""
    return next((a.detail or a.outcome for a in row.attempts if a.outcome == AccessDenied.outcome), None)


def too_many_failures(summary: dict[str, Any], max_failed: float) -> str | None:
    """Why the run failed (the count and the commonest reason), or None if its failures are within
    `max_failed`: below 1 a fraction of the episodes, from 1 on a count."""
    failed, total = summary["failed"], summary["episodes"]
    allowed = max_failed * total if max_failed < 1 else max_failed
    if failed <= allowed:
        return None
    limit = f"{max_failed:.0%} of the episodes" if max_failed < 1 else f"{max_failed:g} episodes"
    commonest = summary.get("commonest_failure") or {}
    reason = f"; commonest reason ({commonest['episodes']}): {commonest['reason']}" if commonest else ""
    return f"{failed} of {total} episodes failed, more than --max-failed allows ({limit}){reason}"


def _ray_work(open_args: dict[str, Any], share: float, make_estimator: EstimatorFactory,
              context: ContextPlan | None = None) -> EpisodeWork:
    return EpisodeWork(reopen_dataset(open_args), make_estimator(share), context)


def _prepared_in(processes: Any) -> str:
    """Where the run's episodes were prepared, for its summary."""
    if processes is None:
        return "threads"
    return "processes, then threads (the pool broke)" if processes.fell_back else "processes"


def score_episodes(
    dataset: EpisodeDataset,
    make_estimator: EstimatorFactory,
    store: RunStore,
    *,
    concurrency: int = 32,
    prefetch: int | None = None,
    executor: Literal["local", "ray"] = "local",
    ray_address: str | None = None,
    ray_workers: int | None = None,
    ray_timeout: float = 30.0,
    on_row: Callable[[EpisodeRow], None] | None = None,
    retry_failed: bool = False,
    score: ScoreTarget | None = None,
    context: ContextPlan | None = None,
    prepare_in_processes: EstimatorFactory | None = None,
) -> dict[str, Any]:
    """Score the episodes of `dataset` not yet in `store`; journal each, then finalize.

    Locally, up to `prefetch` episodes (default: `concurrency`) are prepared ahead of the
    `concurrency` request slots (`gvl.runs.local.run_pipelined`): in this process's
    threads, or with `prepare_in_processes` (a factory of the same estimator, built in
    each worker without a client that sends) in one process per core
    (`gvl.runs.processes`). `retry_failed` also redoes journaled episodes whose row is
    an error. Returns the run summary. `on_row`
    sees every new row (progress display). The per-frame values go to `score`
    (`gvl.runs.score_target`), checked before any scoring and written at the end.
    `context` shows each episode its in-context examples from the dataset
    (`gvl.runs.context`). `gvl.score_dataset` is the entry point built on this.
    """
    if score is not None:
        score.check()  # before hours of scoring, not after
    already = store.finished - store.errors if retry_failed else store.finished
    todo = (i for i in dataset.indices if i not in already)
    rows: Iterator[EpisodeRow]
    stack = contextlib.ExitStack()  # the preparing processes, if any: closed after the rows
    processes = None
    if executor == "ray":
        from gvl.runs.ray_executor import run_on_ray

        work = functools.partial(_ray_work, make_estimator=make_estimator, context=context)
        rows = run_on_ray(todo, dataset.open_args, work, concurrency, ray_address, ray_workers, ray_timeout)
    elif executor == "local":
        work = EpisodeWork(dataset, make_estimator(1.0), context)
        prepare: Callable[[int], Any] = work.prepare
        if prepare_in_processes is not None:
            from gvl.runs.processes import ProcessPreparer

            prepare = processes = stack.enter_context(ProcessPreparer(default_workers(), dataset.open_args,
                                                                      prepare_in_processes, context,
                                                                      local=work.prepare))
        rows = run_pipelined(todo, prepare, work.finish, concurrency=concurrency, prefetch=prefetch)
    else:
        raise ValueError(f"unknown executor {executor!r}")
    # `wall_seconds` times the scoring itself, as a bare client's time is taken: from the client
    # built (a second of SDK import) to the last row journaled; Ray's start-up and the preparing
    # processes' spawning are in it, opening the dataset and writing the outputs are not.
    start = time.monotonic()
    new = 0
    # Closed on any way out (a journal that cannot be written): the episodes in flight finish,
    # so their answers are in the response cache for the rerun, and no more are started.
    with stack, contextlib.closing(rows):
        for row in rows:
            refusal = access_refusal(row)
            if refusal is not None:  # not journaled: with the settings fixed, the rerun asks it
                raise AccessDenied(f"episode {row.episode_id}: the provider refused the request ({refusal}); "
                                   "the run stopped there, nothing more was sent; fix the key, model or URL and rerun")
            store.append(row, replace=retry_failed)
            new += 1
            if on_row is not None:
                on_row(row)
    wall = time.monotonic() - start
    extra = {"wall_seconds": round(wall, 3), "scored_now": new, "resumed_from": len(already & set(dataset.indices)),
             "selected": len(dataset), "executor": executor, "concurrency": concurrency,
             "prepared_in": _prepared_in(processes)}
    return store.finalize(extra, score=score)
