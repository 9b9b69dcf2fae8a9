"""The (state, action) pairs of a `gvl sim generate --actions` set, one row per control step.

Read straight from the LeRobot dataset's Parquet files, so a learner sees exactly the
rows LeRobot's training would load. The policy input is `observation.state` (the
Meta-World observation) joined with `observation.environment_state` (which task's
scene, one-hot): without it a multi-task policy could not tell the tasks apart.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gvl.errors import InputError
from gvl.sim.generate import ACTION_KEY, STATE_KEY, TASK_STATE_KEY


@dataclass(frozen=True)
class Transitions:
    """Every frame of a set in dataset order: policy inputs, actions, episode and frame indices."""

    observations: np.ndarray  # (N, 39 + tasks) float32
    actions: np.ndarray  # (N, 4) float32
    episode_index: np.ndarray  # (N,) int64
    frame_index: np.ndarray  # (N,) int64
    index: np.ndarray  # (N,) int64, the dataset's global frame index (what LeRobot's sample weights key on)

    def __len__(self) -> int:
        return len(self.actions)


def _matrix(table: pa.Table, name: str, source: Path) -> np.ndarray:
    if name not in table.column_names:
        raise InputError(f"{source}: no {name!r} column; generate the set with `gvl sim generate --actions`")
    return np.asarray(table[name].to_pylist(), dtype=np.float32).reshape(len(table), -1)  # (1,): a scalar column


def load_transitions(root: str | Path) -> Transitions:
    """All frames of the LeRobot dataset at `root`, sorted by global index."""
    root = Path(root)
    files = sorted((root / "data").rglob("*.parquet"))
    if not files:
        raise InputError(f"{root}: no data/**/*.parquet (not a LeRobot dataset)")
    table = pa.concat_tables(pq.read_table(f) for f in files).sort_by("index")
    state, task_state = _matrix(table, STATE_KEY, root), _matrix(table, TASK_STATE_KEY, root)
    return Transitions(np.concatenate([state, task_state], axis=1), _matrix(table, ACTION_KEY, root),
                       table["episode_index"].to_numpy(), table["frame_index"].to_numpy(), table["index"].to_numpy())
