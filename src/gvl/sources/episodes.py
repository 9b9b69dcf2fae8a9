"""A dataset of many episodes, and the `--episodes` selection: what every dataset loader is.

A dataset is a list of episode indices and a way to open one episode as a `Trajectory`
when it is needed. Iterating opens episodes one at a time and decodes nothing (frames
are read by the estimator), so a million-episode dataset costs a list of integers.
`open_args` reopen the same dataset in another process (a Ray actor, a preparing process:
`gvl.sources.datasets.reopen_dataset`). The loaders (LeRobot, HDF5, RLDS, manifests)
subclass `EpisodeDataset`; `gvl.sources.datasets.open_dataset` picks one by what a path is.
"""
from __future__ import annotations

import re
from typing import Any, Iterator, Sequence

from gvl.errors import InputError
from gvl.types import Trajectory


def parse_episodes(spec: str | Sequence[int] | None, available: Sequence[int]) -> list[int]:
    """The selected episode indices, in order: `0:100` (a half-open range), `3,7,9`, `0:10,50:60`, `5`.

    `available` are the dataset's episode indices (sorted). A range is clipped to them; a
    single index that does not exist is an error, since the user named it.
    """
    if spec is None:
        return list(available)
    present = set(available)
    if not isinstance(spec, str):
        missing = [i for i in spec if i not in present]
        if missing:
            raise InputError(f"episodes {missing[:10]} are not in the dataset ({len(present)} episodes)")
        return list(dict.fromkeys(int(i) for i in spec))
    chosen: list[int] = []
    for part in filter(None, (p.strip() for p in spec.split(","))):
        match = re.fullmatch(r"(-?\d*):(-?\d*)", part)
        if match:
            lo = int(match[1]) if match[1] else min(present, default=0)
            hi = int(match[2]) if match[2] else max(present, default=-1) + 1
            chosen.extend(i for i in available if lo <= i < hi)
        elif re.fullmatch(r"\d+", part):
            if int(part) not in present:
                raise InputError(f"episode {part} is not in the dataset ({len(present)} episodes)")
            chosen.append(int(part))
        else:
            raise InputError(f"--episodes {spec!r}: expected ranges like 0:100 or lists like 3,7,9")
    return list(dict.fromkeys(chosen))


class EpisodeDataset:
    """Base of the dataset sources: selection, length, lazy iteration, reopening."""

    name: str
    source: str

    def __init__(self, available: Sequence[int], episodes: str | Sequence[int] | None, open_args: dict[str, Any]):
        self.indices = parse_episodes(episodes, available)
        self.open_args = open_args

    def __len__(self) -> int:
        return len(self.indices)

    def __iter__(self) -> Iterator[Trajectory]:
        for index in self.indices:
            yield self.episode(index)

    def episode(self, index: int) -> Trajectory:
        """Episode `index` (a dataset index, not a position in the selection)."""
        raise NotImplementedError

    def identity(self, index: int) -> dict[str, Any]:
        """What is known of episode `index` without opening it (`id`, `task`, `metadata`), so an
        episode that cannot be opened still gets a row that joins back to its source."""
        return {"id": f"{self.name}/episode_{index:06d}", "task": None,
                "metadata": {"episode_index": index, "dataset": self.name, "source": self.source}}

    @property
    def has_goals(self) -> bool:
        """Whether its episodes can carry goal images (for estimators that need one)."""
        return False

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.source!r}, {len(self)} episodes)"
