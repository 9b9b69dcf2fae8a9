"""`gvl.score_dataset`: a dataset scored into a run directory, from settings, in one call.

The one batch entry point: `gvl score`, the demo, `gvl bench` and Ray workers all come
through here, so a run started from Python and one started from the shell are the same
run (same config.json, same resume rules, same rows).

    from gvl import score_dataset
    from gvl.settings import ClientSettings, GVLSettings
    summary = score_dataset("lerobot/aloha_sim_insertion_human",
                            GVLSettings(client=ClientSettings(model="gemini-2.5-flash")), "runs/aloha")
"""
from __future__ import annotations

import functools
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping

from gvl.settings import (DatasetSettings, EstimatorSettings, RunSettings, ScoreSettings, estimator_for,
                          identity_values)

if TYPE_CHECKING:
    from gvl.runs.rows import EpisodeRow


def score_settings(source: str | Path | DatasetSettings, estimator: EstimatorSettings | Mapping[str, Any],
                   run: RunSettings | None = None) -> ScoreSettings:
    dataset = source if isinstance(source, DatasetSettings) else DatasetSettings(source=str(source))
    return ScoreSettings(dataset=dataset, estimator=estimator, run=run or RunSettings())


def score_dataset(
    source: str | Path | DatasetSettings,
    estimator: EstimatorSettings | Mapping[str, Any],
    output: str | Path,
    *,
    run: RunSettings | None = None,
    on_row: Callable[[EpisodeRow], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Score every selected episode of `source` not yet in run directory `output`; the run summary.

    `source` is a path or hub id (every episode, default views) or `DatasetSettings`;
    `estimator` is an estimator's settings (or their JSON form). An existing `output` with
    the same answer-changing settings is resumed; with others it is refused. `on_row` sees
    each new row as it is journaled, `on_start(selected, to_score)` the counts before the
    first (a progress display).
    """
    from gvl.runs.score import score_episodes
    from gvl.runs.score_target import target_for
    from gvl.runs.store import RunStore

    settings = score_settings(source, estimator, run)
    dataset = settings.dataset.open()
    settings.estimator.check_dataset(dataset)
    context = context_plan(settings, dataset)
    config = {**settings.config(), **({"context": context.describe()} if context else {})}
    store = RunStore(output, config, identity=settings.identity())
    score = target_for(dataset, Path(output), provenance(settings), name=settings.run.score_name,
                       repo_id=settings.dataset.repo_id, spread=getattr(settings.estimator, "permutations", 1) > 1)
    try:
        done = store.finished - store.errors if settings.run.retry_failed else store.finished
        to_score = sum(i not in done for i in dataset.indices)
        if on_start is not None:
            on_start(len(dataset), to_score)
        return score_episodes(
            dataset, functools.partial(estimator_for, settings.estimator, settings.run), store,
            concurrency=settings.run.concurrency, prefetch=settings.run.prefetch, executor=settings.run.executor,
            ray_address=settings.run.ray_address, ray_workers=settings.run.ray_workers,
            ray_timeout=settings.run.ray_timeout, on_row=on_row, retry_failed=settings.run.retry_failed, score=score,
            context=context, prepare_in_processes=process_preparer(settings, to_score))
    finally:
        store.close()


# `--prepare-in auto` prepares in processes from this many episodes to score, on this many cores
PROCESSES_FROM = 32
PROCESSES_FROM_CORES = 4


def process_preparer(settings: ScoreSettings, episodes: int) -> Any:
    """The estimator factory the preparing processes use (`gvl.runs.processes`), or None for threads.

    `auto` takes processes where they pay: a hosted model (a local one would be loaded
    once per process), an estimator that prepares frames, at least `PROCESSES_FROM_CORES`
    cores and a batch of at least `PROCESSES_FROM` episodes (a process costs a second or
    two to start). On two cores threads are as fast in the pipe (the throughput
    benchmark); two threads prepared 1.6x faster than one, so about a quarter of the work
    holds the GIL, and by Amdahl's law threads stop scaling near 2.2x on four cores and
    2.8x on eight, where processes keep scaling."""
    from gvl.runs.local import default_workers
    from gvl.settings import HOSTED, estimator_for

    where, client = settings.run.prepare_in, getattr(settings.estimator, "client", None)
    if settings.run.executor != "local" or client is None or where == "threads":
        return None
    if where == "auto" and (client.family() not in HOSTED or default_workers() < PROCESSES_FROM_CORES
                            or episodes < PROCESSES_FROM):
        return None
    return functools.partial(estimator_for, settings.estimator, settings.run, sending=False)


def estimate_dataset(source: str | Path | DatasetSettings, estimator: EstimatorSettings | Mapping[str, Any]) -> Any:
    """What scoring `source` would send and cost (a `gvl.dryrun.DryRunEstimate`); sends nothing."""
    from gvl.dryrun import estimate
    from gvl.runs.context import ContextExamples

    settings = score_settings(source, estimator)
    dataset = settings.dataset.open()
    context = context_plan(settings, dataset)
    examples_for = ContextExamples(dataset, context).for_trajectory if context else None
    return estimate(estimator_for(settings.estimator, settings.run, 1.0, sending=False), iter(dataset),  # streamed
                    examples_for=examples_for)


def context_plan(settings: ScoreSettings, dataset: Any) -> Any:
    """The run's `gvl.runs.context.ContextPlan` (None without --context-episodes), drawn before any request."""
    if not settings.dataset.context_episodes:
        return None
    from gvl.runs.context import plan_context

    return plan_context(dataset, settings.dataset.context_episodes, settings.dataset.context_from,
                        settings.estimator.seed)  # type: ignore[attr-defined]  # GVL settings: ScoreSettings checks


def provenance(settings: ScoreSettings) -> dict[str, Any]:
    """What made a score's values, for its LeRobot `info`: gvl's version and every setting that
    changes an answer (estimator, model, prompt template, frames, seed, cameras, ...), less the
    source (the score sits beside its dataset, or names it)."""
    from gvl import __version__

    answer_changing = identity_values(settings)
    answer_changing["dataset"].pop("source", None)
    return {"producer": "gvl", "gvl_version": __version__, "estimator": settings.estimator.name,
            "model": getattr(settings.estimator, "model", None), "settings": answer_changing}
