"""A generated set read back with what its manifest knows: success labels and goal images.

The LeRobot layout has no field for an episode's success, so rows scored from the plain
dataset carry no label; this view adds the simulator's label (and the episode kind) to
each trajectory's metadata, where the run directory picks them up for detection and
reports.

It can also give each episode a goal image for goal-conditioned baselines such as the
`embedding` estimator: the last frame of a *different* successful expert episode of the
same task, so no episode is ever compared with its own ending (which would make every
episode, failed or not, look like it reaches its goal).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

from gvl.sim.generate import read_manifest
from gvl.sources.datasets import open_dataset
from gvl.sources.cameras import CameraLayout
from gvl.sources.episodes import EpisodeDataset
from gvl.types import Trajectory


def reference_episodes(rows: Iterable[Mapping]) -> dict[int, int | None]:
    """Episode index -> the successful expert of the same task whose last frame is its goal.

    The reference is the lowest-indexed successful expert of the task other than the
    episode itself; None when the task has no such episode.
    """
    rows = list(rows)
    experts: dict[str, list[int]] = {}
    for row in sorted(rows, key=lambda r: r["episode_index"]):
        if row["kind"] == "expert" and row["success"]:
            experts.setdefault(row["task"], []).append(int(row["episode_index"]))
    references = {}
    for row in rows:
        index = int(row["episode_index"])
        others = [i for i in experts.get(row["task"], []) if i != index]
        references[index] = others[0] if others else None
    return references


class SimDataset(EpisodeDataset):
    """The episodes of a `gvl sim generate` folder, labelled, optionally with reference goals."""

    def __init__(self, root: str | Path, *, episodes: str | Sequence[int] | None = None,
                 cameras: Sequence[str] | None = None, camera_layout: CameraLayout = "row", reference_goals: bool = False):
        self.root = Path(root)
        self.manifest = {int(row["episode_index"]): row for row in read_manifest(self.root)}
        self.inner = open_dataset(self.root, cameras=cameras, camera_layout=camera_layout)
        super().__init__(self.inner.indices, episodes, {
            "opener": SimDataset, "root": str(self.root), "episodes": episodes,
            "cameras": list(cameras) if cameras else None, "camera_layout": camera_layout,
            "reference_goals": reference_goals})
        self.name, self.source = self.inner.name, self.inner.source
        self.references = reference_episodes(self.manifest.values()) if reference_goals else {}
        self._goals: dict[int, np.ndarray] = {}

    @property
    def has_goals(self) -> bool:
        return bool(self.references)

    def _goal(self, reference: int) -> np.ndarray:
        if reference not in self._goals:
            frames = self.inner.episode(reference).frames
            self._goals[reference] = frames.read([len(frames) - 1])[0]
        return self._goals[reference]

    def episode(self, index: int) -> Trajectory:
        trajectory = self.inner.episode(index)
        row = self.manifest.get(index, {})
        metadata = {**trajectory.metadata, "success": row.get("success"), "kind": row.get("kind"),
                    "sim_task": row.get("task"), "seed": row.get("seed")}
        reference = self.references.get(index)
        if reference is None:
            return dataclasses.replace(trajectory, metadata=metadata)
        metadata["goal_episode"] = reference
        return dataclasses.replace(trajectory, goal=self._goal(reference), metadata=metadata)
