"""RA-BC frame weights as LeRobot 0.7 computes them (`lerobot.rewards.RABCWeights`) from gvl's score.

LeRobot's Reward-Aligned Behaviour Cloning weighs frame t by its progress over the next
`chunk_size` frames, delta = progress[t + chunk] - progress[t] (the episode's last frame
past its end): weight 1 above `kappa`, a soft weight between 0 and `kappa`, 0 when
progress falls, normalised by the mean over the scored frames. It reads the progress from
the dataset's own score file (`DATASET/scores/<name>.parquet`, the one `gvl score` writes
into a local LeRobot folder), signal `gvl.progress`. The weights are LeRobot's own,
computed by its class for every frame; gvl then samples frames in proportion to them, as
for AWR (LeRobot applies them to per-sample losses, which ACT and Diffusion Policy lack).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gvl.sim.imitation.selections import RABC, Selection
from gvl.sim.imitation.transitions import Transitions


def lerobot_rabc_weights(dataset: Path, score: Path, transitions: Transitions, *, chunk_size: int,
                         kappa: float) -> np.ndarray:
    """`RABCWeights`' weight of every frame of `transitions`, from the score file `score` of `dataset`."""
    import pyarrow.parquet as pq
    import torch
    from lerobot.datasets import LeRobotDataset
    from lerobot.rewards import RABCWeights

    from gvl.runs.scores import DATASET_KEY, PROGRESS

    repo_id = json.loads(pq.read_schema(score).metadata[DATASET_KEY])["repo_id"]  # LeRobot checks the identity
    weighter = RABCWeights(LeRobotDataset(repo_id, root=dataset), score_name=score.stem, signal_name=PROGRESS,
                           chunk_size=chunk_size, kappa=kappa, device=torch.device("cpu"))
    weights, _ = weighter.compute_batch_weights({"index": torch.as_tensor(transitions.index)})
    return weights.numpy().astype(float)


def rabc(dataset: Path, score: Path, transitions: Transitions, *, chunk_size: int, kappa: float) -> Selection:
    """All episodes, frames weighted by LeRobot's RA-BC weights."""
    weights = lerobot_rabc_weights(dataset, score, transitions, chunk_size=chunk_size, kappa=kappa)
    return Selection(f"rabc(chunk={chunk_size})", RABC, None, weights,
                     tuple(int(e) for e in np.unique(transitions.episode_index[weights > 0])))


def rabc_unavailable(dataset: Path, score: Path) -> str | None:
    """Why RA-BC cannot be computed here (None when it can): LeRobot >= 0.7, and the score inside the dataset."""
    from gvl.runs.score_target import lerobot_scores_available

    if not lerobot_scores_available():
        return "the rabc selection is left out: LeRobot's RABCWeights needs LeRobot >= 0.7 (Python >= 3.12)"
    if score.resolve().parent != (dataset / "scores").resolve():
        return (f"the rabc selection is left out: LeRobot reads scores from {dataset / 'scores'}, "
                f"and this run's score is {score}")
    return None
