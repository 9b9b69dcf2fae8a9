"""Where a run's score goes, and publishing it there from the run's episode rows.

A local LeRobot dataset gets its score where LeRobot looks: `<root>/scores/<name>.parquet`.
Any other source (HDF5, RLDS, a manifest, a hub download inside the Hugging Face cache,
which must stay read-only) gets the same file in the run directory, `RUN_DIR/scores/`.

Publishing goes through LeRobot's own `lerobot.datasets.add_scores` when LeRobot >= 0.7 is
installed and the dataset is v3.0 (LeRobot's writer is then the one that decides what a
score file is); otherwise `gvl.runs.scores.write_score` writes a file LeRobot reads
unchanged. Either way the values come from `episode_signals`, one rule for both.

The score is derived from the run's journal, like episodes.parquet, so it is rewritten
whole when a run finishes; a score of that name made with other settings is refused
rather than overwritten.
"""
from __future__ import annotations

import importlib.metadata
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import numpy as np
import pyarrow.parquet as pq

from gvl.errors import InputError
from gvl.runs.rows import EpisodeRow
from gvl.runs.scores import (INFO_KEY, PROGRESS, SCORES_DIR, descriptors_for, episode_signals, episode_table, score_info,
                             write_score)

DEFAULT_NAME = "gvl"
Rows = Callable[[], Iterator[EpisodeRow]]  # the run's episode rows, in episode order, re-readable


@dataclass(frozen=True)
class ScoreTarget:
    """One score: its name, the folder holding `scores/`, the dataset identity and `info`."""

    name: str
    root: Path
    repo_id: str
    info: dict[str, Any]
    spread: bool = False
    total_episodes: int | None = None
    total_frames: int | None = None
    lerobot_root: Path | None = field(default=None)  # a v3.0 dataset LeRobot's writer can open

    @property
    def path(self) -> Path:
        return self.root / SCORES_DIR / f"{self.name}.parquet"

    def check(self) -> None:
        """Refuse early (before any scoring) a score of this name made with other settings."""
        if not self.path.exists():
            return
        try:
            old = json.loads(pq.read_schema(self.path).metadata[INFO_KEY]).get("provenance")
        except Exception as exc:  # not a score file at all: still not ours to overwrite
            raise InputError(f"{self.path}: exists and is not a readable score ({exc}); "
                             "choose another --score-name or delete it") from exc
        if old != self.info["provenance"]:
            raise InputError(f"{self.path}: a score named {self.name!r} made with other settings exists; "
                             "choose another --score-name or delete it")

    def publish(self, rows: Rows) -> Path | None:
        """Write the score of every episode with frames in `rows` (an error row's frames are NaN);
        None when no episode has frames (nothing to join a score with)."""
        self.check()
        framed = [(int(r.episode_index), int(r.num_frames_total)) for r in rows() if r.num_frames_total]
        if not framed:
            return None
        if self.lerobot_root is not None and lerobot_scores_available():
            return self._publish_with_lerobot(rows)
        identity = {"lerobot_version": None, "repo_id": self.repo_id, "revision": None,
                    "total_episodes": self.total_episodes if self.total_episodes is not None else len(framed),
                    "total_frames": self.total_frames if self.total_frames is not None else sum(n for _, n in framed)}
        return write_score(self.path, identity, self.info, self._tables(rows))

    def _tables(self, rows: Rows):
        next_index = 0
        for row in rows():
            n = int(row.num_frames_total or 0)
            if n <= 0:
                continue
            offset = (row.metadata or {}).get("index_offset")
            offset = next_index if offset is None else int(offset)
            yield episode_table(int(row.episode_index), offset, episode_signals(row, self.spread))
            next_index = offset + n

    def _publish_with_lerobot(self, rows: Rows) -> Path:
        from lerobot.datasets import LeRobotDataset, add_scores

        by_episode = {int(r.episode_index): r for r in rows() if r.num_frames_total}
        dataset = LeRobotDataset(self.repo_id, root=self.lerobot_root, episodes=sorted(by_episode))

        def score(episode_index: int):
            signals = episode_signals(by_episode.pop(episode_index), self.spread)
            return np.arange(len(signals[PROGRESS]), dtype=np.int64), signals

        add_scores(dataset, self.name, score, info=self.info, episodes=sorted(by_episode), resume=False,
                   overwrite=True)
        return self.path


def lerobot_version() -> tuple[int, int] | None:
    """(major, minor) of the LeRobot installed here; None if none is (or its version is unreadable)."""
    try:
        major, minor = (int(p) for p in importlib.metadata.version("lerobot").split(".")[:2])
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return None
    return major, minor


def lerobot_scores_available() -> bool:
    """LeRobot >= 0.7 (the `lerobot.scores` API) importable here."""
    if (lerobot_version() or (0, 0)) < (0, 7):
        return False
    try:
        from lerobot.datasets import add_scores  # noqa: F401  (needs LeRobot's dataset extra)
    except ImportError:
        return False
    return True


def default_repo_id(root: Path) -> str:
    """LeRobot's repo id for a dataset folder: a hub cache snapshot's own id, else the last two
    path parts (LeRobot keeps datasets at $HF_LEROBOT_HOME/<user>/<name>)."""
    for part in root.resolve().parts:
        if part.startswith("datasets--"):
            return part.removeprefix("datasets--").replace("--", "/", 1)
    return f"{root.parent.name}/{root.name}"


def _in_hub_cache(root: Path) -> bool:
    return any(part.startswith("datasets--") for part in root.resolve().parts)


def target_for(dataset: Any, run_dir: Path, provenance: Mapping[str, Any], *, name: str = DEFAULT_NAME,
               repo_id: str | None = None, spread: bool = False) -> ScoreTarget:
    """The score of a run over `dataset`: in a local LeRobot dataset's own `scores/`, else in `run_dir`."""
    info = score_info(provenance, descriptors_for(spread))
    if not name.strip() or name.startswith(".") or "/" in name or "\\" in name:
        raise InputError(f"score name {name!r}: must be a file name without a leading dot")
    root, lerobot_info = getattr(dataset, "root", None), getattr(dataset, "info", None)  # a LeRobot dataset's meta/info.json
    total_frames = getattr(lerobot_info, "total_frames", None)
    if root is not None and total_frames is not None:
        root = Path(root)
        local = not _in_hub_cache(root)
        v3 = str(getattr(lerobot_info, "codebase_version", "")).startswith("v3")
        return ScoreTarget(name, root if local else Path(run_dir), repo_id or default_repo_id(root), info, spread,
                           int(lerobot_info.total_episodes), int(total_frames), root if local and v3 else None)
    return ScoreTarget(name, Path(run_dir), repo_id or getattr(dataset, "name", "dataset"), info, spread)
