"""RA-BC frame weights as LeRobot 0.7 computes them (`lerobot.rewards.RABCWeights`) from gvl's score.

LeRobot's Reward-Aligned Behaviour Cloning weighs frame t by its progress over the next
`chunk_size` frames, delta = progress[t + chunk] - progress[t] (the episode's last frame
past its end): weight 1 above `kappa`, a soft weight between 0 and `kappa`, 0 when
progress falls, normalised by the mean over the scored frames. It reads the progress from
the dataset's own score file (`<root>/scores/<name>.parquet`), signal `gvl.progress`; a
run whose score sits in its own folder (a `gvl sim generate` set scored with reference
goals) is shown to LeRobot through a view of the dataset: links to its meta/, data/ and
videos/, and to the run's scores/. The weights are LeRobot's own,
computed by its class for every frame; gvl then samples frames in proportion to them, as
for AWR (LeRobot applies them to per-sample losses, which ACT and Diffusion Policy lack).
"""
from __future__ import annotations

import json
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np

from gvl.sim.imitation.selections import RABC, Selection
from gvl.sim.imitation.transitions import Transitions


@contextmanager
def dataset_with_score(dataset: Path, score: Path) -> Iterator[Path]:
    """A folder LeRobot opens as `dataset` whose scores/ holds `score` (the dataset itself when it does)."""
    from gvl.runs.scores import SCORES_DIR

    if score.resolve().parent == (dataset / SCORES_DIR).resolve():
        yield dataset
        return
    with tempfile.TemporaryDirectory(prefix="gvl-rabc-") as tmp:
        view = Path(tmp) / dataset.name
        view.mkdir()
        for part in ("meta", "data", "videos"):
            if (dataset / part).exists():
                (view / part).symlink_to((dataset / part).resolve())
        (view / SCORES_DIR).symlink_to(score.parent.resolve())
        yield view


def lerobot_rabc_weights(dataset: Path, score: Path, transitions: Transitions, *, chunk_size: int,
                         kappa: float) -> np.ndarray:
    """`RABCWeights`' weight of every frame of `transitions`, from the score file `score` of `dataset`."""
    import pyarrow.parquet as pq
    import torch
    from lerobot.datasets import LeRobotDataset
    from lerobot.rewards import RABCWeights

    from gvl.runs.scores import DATASET_KEY, PROGRESS

    repo_id = json.loads(pq.read_schema(score).metadata[DATASET_KEY])["repo_id"]  # LeRobot checks the identity
    with dataset_with_score(dataset, score) as root:  # RABCWeights reads every value it needs here
        weighter = RABCWeights(LeRobotDataset(repo_id, root=root), score_name=score.stem, signal_name=PROGRESS,
                               chunk_size=chunk_size, kappa=kappa, device=torch.device("cpu"))
    index = torch.tensor(transitions.index)  # a copy: the Arrow-backed array is read-only
    weights, _ = weighter.compute_batch_weights({"index": index})
    return weights.numpy().astype(float)


def rabc(dataset: Path, score: Path, transitions: Transitions, *, chunk_size: int, kappa: float) -> Selection:
    """All episodes, frames weighted by LeRobot's RA-BC weights."""
    weights = lerobot_rabc_weights(dataset, score, transitions, chunk_size=chunk_size, kappa=kappa)
    return Selection(f"rabc(chunk={chunk_size})", RABC, None, weights,
                     tuple(int(e) for e in np.unique(transitions.episode_index[weights > 0])))


def rabc_unavailable() -> str | None:
    """Why RA-BC cannot be computed here (None when it can): it takes LeRobot >= 0.7's own class."""
    from gvl.runs.score_target import lerobot_scores_available

    if not lerobot_scores_available():
        return "the rabc selection is left out: LeRobot's RABCWeights needs LeRobot >= 0.7 (Python >= 3.12)"
    return None
