"""Episodes of an RLDS/TFDS builder folder (Open X-Embodiment), behind the optional `rlds` extra.

An RLDS episode is a record whose `steps` hold `observation/<camera>` images and,
per step, `language_instruction`. `tensorflow_datasets` reads the builder folder
(`dataset_info.json`, `features.json`, tfrecord shards); it needs TensorFlow, which is
large, so it is imported only here and only when such a folder is opened.
Episode i is read with the split slice `train[i:i+1]`, when first asked for frames.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from gvl.errors import InputError
from gvl.sources.cameras import choose_cameras, combined
from gvl.sources.datasets import EpisodeDataset
from gvl.sources.indices import checked_indices
from gvl.types import Trajectory


def _tfds():
    try:
        import tensorflow_datasets as tfds
    except ImportError as exc:
        raise InputError("reading RLDS/TFDS folders needs tensorflow-datasets and tensorflow: "
                         "pip install 'gvl[rlds]'") from exc
    return tfds


def builder_folder(path: Path) -> Path:
    """The folder holding dataset_info.json: `path` itself or its newest version subfolder."""
    if (path / "dataset_info.json").is_file():
        return path
    versions = sorted(p.parent for p in path.glob("*/dataset_info.json"))
    if not versions:
        raise InputError(f"{path}: not a TFDS builder folder (no dataset_info.json)")
    return versions[-1]


class _EpisodeSteps:
    """Loads one episode's steps on first use, then serves frames from memory."""

    def __init__(self, builder, split: str, index: int):
        self.builder, self.split, self.index = builder, split, index
        self.steps: list[dict] | None = None

    def load(self) -> list[dict]:
        if self.steps is None:
            tfds = _tfds()
            dataset = self.builder.as_dataset(split=f"{self.split}[{self.index}:{self.index + 1}]")
            episode = next(iter(tfds.as_numpy(dataset)))
            self.steps = list(episode["steps"])
        return self.steps


class RLDSFrames:
    def __init__(self, steps: _EpisodeSteps, camera: str, length: int):
        self.steps, self.camera, self.length = steps, camera, length

    def __len__(self) -> int:
        return self.length

    def read(self, indices: Sequence[int]) -> list[np.ndarray]:
        checked = checked_indices(indices, self.length, f"RLDS episode {self.steps.index} camera {self.camera}")
        steps = self.steps.load()
        return [np.asarray(steps[i]["observation"][self.camera], dtype=np.uint8)[..., :3].copy() for i in checked]


class RLDSDataset(EpisodeDataset):
    def __init__(self, path: str | Path, *, episodes=None, cameras: Sequence[str] | None = None,
                 camera_layout: str = "row", task: str | None = None, split: str = "train"):
        tfds = _tfds()
        self.path = builder_folder(Path(path))
        self.source, self.name = str(path), Path(path).name
        self.split, self.task_override, self.camera_layout = split, task, camera_layout
        self.builder = tfds.builder_from_directory(str(self.path))
        observation = self.builder.info.features["steps"]["observation"]
        images = [k for k, f in observation.items() if len(getattr(f, "shape", ())) == 3]
        if not images:
            raise InputError(f"{self.path}: no image observations in the steps")
        self.cameras = choose_cameras(cameras, images, self.path, "image observations")
        total = self.builder.info.splits[split].num_examples
        super().__init__(range(total), episodes, {"source": self.source, "episodes": episodes,
                                                  "cameras": self.cameras, "camera_layout": camera_layout, "task": task})

    def episode(self, index: int) -> Trajectory:
        steps = _EpisodeSteps(self.builder, self.split, index)
        loaded = steps.load()  # RLDS has no per-episode length index: the steps say how long it is
        views = [RLDSFrames(steps, c, len(loaded)) for c in self.cameras]
        frames = combined(views, self.cameras, self.camera_layout)
        instruction = loaded[0].get("language_instruction") if loaded else None
        if isinstance(instruction, bytes):
            instruction = instruction.decode()
        return Trajectory(id=f"{self.name}/episode_{index:06d}", frames=frames,
                          task=self.task_override or instruction or None,
                          metadata={"episode_index": index, "dataset": self.name, "source": self.source,
                                    "cameras": list(self.cameras)})
