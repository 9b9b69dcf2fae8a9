"""In-context examples drawn from the scored dataset itself (`--context-episodes K`).

`plan_context` picks the pool once, on the driver, before any request: the episodes the
user named (`--context-from 0:5`), else those labelled successful (in a seeded order, so
the examples are a sample of the dataset's successes, not its first episodes; the same
seed gives the same pool). The plan is small plain data: it goes into config.json and,
pickled, to Ray workers, where `ContextExamples` loads each example episode once.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from gvl.errors import InputError
from gvl.method.context import Candidate, candidates_to_keep, choose_examples
from gvl.method.order import derive_seed
from gvl.sources.episodes import EpisodeDataset, parse_episodes
from gvl.types import Trajectory


@dataclass(frozen=True)
class ContextPlan:
    """K examples per episode, chosen from `pool` (see `gvl.method.context`)."""

    k: int
    pool: tuple[Candidate, ...]
    drawn_from: str  # "labels" or the user's --context-from selection

    def for_episode(self, index: int, task: str | None) -> tuple[Candidate, ...]:
        return choose_examples(self.pool, self.k, index, task)

    def describe(self) -> dict[str, Any]:
        """The plan as config.json records it."""
        return {"context_episodes": self.k, "drawn_from": self.drawn_from,
                "pool": [{"episode_index": c.index, "episode_id": c.id, "task": c.task} for c in self.pool]}


def plan_context(dataset: EpisodeDataset, k: int, context_from: str | None, seed: int) -> ContextPlan:
    """The pool of `k`-shot examples for `dataset`; reads episode metadata, no frames."""
    if k < 1:
        raise InputError(f"--context-episodes must be at least 1, got {k}")
    everything = _all_indices(dataset)
    if context_from is not None:
        chosen = parse_episodes(context_from, everything)
        drawn_from = context_from
    else:
        labels = {i: dataset.episode(i).metadata.get("success") for i in everything}
        if all(label is None for label in labels.values()):
            raise InputError(f"{dataset.source}: no success labels to draw in-context examples from; "
                             "name the example episodes with --context-from (e.g. 0:5)")
        chosen = [i for i in everything if labels[i] is True]
        order = np.random.default_rng(derive_seed(seed, "context")).permutation(len(chosen))
        chosen = [chosen[j] for j in order]
        drawn_from = "labels"
    if len(chosen) < k:
        raise InputError(f"{dataset.source}: {k} in-context example(s) asked for, but only {len(chosen)} "
                         f"episode(s) to draw them from ({'successful' if context_from is None else context_from})")
    candidates = [Candidate(i, (t := dataset.episode(i)).id, t.task) for i in chosen]
    return ContextPlan(k, candidates_to_keep(candidates, k), drawn_from)


def _all_indices(dataset: EpisodeDataset) -> list[int]:
    """Every episode of the dataset, not only the scored selection: examples may come from outside it."""
    from gvl.sources.datasets import reopen_dataset

    if dataset.open_args.get("episodes") is None:
        return list(dataset.indices)
    return list(reopen_dataset(dataset.open_args, episodes=None).indices)


class ContextExamples:
    """The example trajectories of each episode, each loaded once (frames stay lazy)."""

    def __init__(self, dataset: EpisodeDataset, plan: ContextPlan):
        self.dataset = dataset
        self.plan = plan
        self._loaded: dict[int, Trajectory] = {}
        self._lock = threading.Lock()

    def for_trajectory(self, trajectory: Trajectory) -> list[Trajectory]:
        index = trajectory.metadata.get("episode_index")
        return [self._episode(c.index) for c in self.plan.for_episode(-1 if index is None else int(index),
                                                                        trajectory.task)]

    def _episode(self, index: int) -> Trajectory:
        with self._lock:
            if index not in self._loaded:
                self._loaded[index] = self.dataset.episode(index)
            return self._loaded[index]
