"""Run directories for the application tests, written by the real `gvl.runs.store` writer.

Writing through `RunStore` and `EpisodeRow` (not hand-made JSON) means the tests read
exactly the format `gvl score` writes, so the two cannot drift apart.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from gvl.method.voc import voc as voc_of
from gvl.runs.score_target import target_for
from gvl.runs.rows import EpisodeRow
from gvl.runs.store import RunStore
from gvl.sources.array import ArrayFrames
from gvl.types import Prediction, Trajectory


@dataclass
class Episode:
    """One scored episode; `values=None` is a failed prediction (status `unparseable`)."""

    values: Sequence[float | None] | None
    voc: float | None = None  # default: the VOC of `values`
    success: bool | None = None
    dataset: str | None = "ds"
    task: str | None = "put the cup on the plate"
    num_frames: int = 10
    frame_indices: Sequence[int] | None = None  # default: evenly spread over the episode
    source: str | None = None
    id: str | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    descriptions: Sequence[str] = ()  # what the model said of each sampled frame


def write_run(root: Path, episodes: Sequence[Episode], config: dict | None = None, dataset: Any = None) -> Path:
    """A finished run; its score goes where `gvl score` puts it for `dataset` (a local LeRobot
    dataset's own scores/, else the run directory)."""
    store = RunStore(root, config or {"source": "test", "estimator": "gvl", "model": "test-model"})
    for index, e in enumerate(episodes):
        frames = np.zeros((e.num_frames, 8, 8, 3), dtype=np.uint8)
        meta = {"episode_index": index, "dataset": e.dataset, "success": e.success, "source": e.source, **e.metadata}
        trajectory = Trajectory(e.id or f"episode_{index}", ArrayFrames(frames), task=e.task, metadata=meta)
        store.append(EpisodeRow.from_prediction(trajectory, _prediction(trajectory, e)))
    store.finalize(score=target_for(dataset, root, {"producer": "test"}))
    store.close()
    return root


def _prediction(trajectory: Trajectory, e: Episode) -> Prediction:
    n = len(e.values) if e.values is not None else 3
    indices = tuple(e.frame_indices) if e.frame_indices is not None else tuple(
        np.linspace(0, e.num_frames - 1, n).round().astype(int).tolist())
    if e.values is None:
        return Prediction(trajectory.id, indices, (math.nan,) * n, "unparseable", None, "gvl",
                          model="test-model", task=e.task, num_frames_total=e.num_frames)
    values = tuple(math.nan if v is None else float(v) for v in e.values)
    voc = e.voc if e.voc is not None else voc_of(values)
    return Prediction(trajectory.id, indices, values, "ok", voc, "gvl", model="test-model", task=e.task,
                      num_frames_total=e.num_frames, descriptions=tuple(e.descriptions))


def rising(n: int = 5) -> list[float]:
    return np.linspace(0, 1, n).tolist()
