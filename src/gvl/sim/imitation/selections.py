"""The paper's ways of choosing training data, each as one weight per frame.

Every selection is a vector of frame weights over the whole set, so one sampler serves
them all: filtering gives weight 1 to the frames of kept episodes and 0 to the rest;
AWR gives each frame exp(tau * (v[k+1] - v[k])), clipped (`gvl weights`' definition).

- `all`: every episode (the baseline the paper beats);
- `oracle`: the episodes the simulator labelled successes (the ceiling for filtering);
- `voc>t`: the episodes whose VOC (or SuccessVQA probability) is above t, as `gvl filter` keeps them;
- `awr`: all episodes, frames weighted by the estimator's progress gains;
- `rabc`: all episodes, frames weighted by LeRobot's RA-BC weights of the same progress (`rabc.py`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from gvl.apps.filter import select
from gvl.apps.rundir import Run
from gvl.apps.weights import WeightSettings, run_weights

ALL, ORACLE, VOC, AWR, RABC = "all", "oracle", "voc", "awr", "rabc"


@dataclass(frozen=True)
class Selection:
    """A named choice of training frames: `weights[i]` is frame i's sampling weight."""

    name: str
    method: str
    threshold: float | None
    weights: np.ndarray
    episodes: tuple[int, ...]  # episodes with any weight

    def __post_init__(self) -> None:
        if self.weights.size and (np.any(~np.isfinite(self.weights)) or np.any(self.weights < 0)):
            raise ValueError(f"selection {self.name}: weights must be finite and non-negative")


def keep_episodes(name: str, method: str, threshold: float | None, episode_index: np.ndarray,
                  kept: Iterable[int]) -> Selection:
    """Weight 1 on the frames of the `kept` episodes, 0 elsewhere."""
    kept = sorted(set(int(e) for e in kept))
    weights = np.isin(episode_index, kept).astype(float)
    return Selection(name, method, threshold, weights, tuple(e for e in kept if e in set(episode_index.tolist())))


def all_data(episode_index: np.ndarray) -> Selection:
    return keep_episodes(ALL, ALL, None, episode_index, np.unique(episode_index))


def oracle(episode_index: np.ndarray, manifest: Sequence[Mapping]) -> Selection:
    """The simulator's own success labels (from the generated set's manifest)."""
    return keep_episodes(ORACLE, ORACLE, None, episode_index,
                         (int(row["episode_index"]) for row in manifest if row["success"]))


def voc_filtered(episode_index: np.ndarray, run: Run, threshold: float) -> Selection:
    """The episodes `gvl filter --threshold t` keeps: VOC (or P(success)) strictly above t."""
    return keep_episodes(f"voc>{threshold:g}", VOC, threshold, episode_index, select(run, threshold).episode_indices)


def awr(episode_index: np.ndarray, frame_index: np.ndarray, progress: Mapping[tuple[int, int], float],
        settings: WeightSettings) -> Selection:
    """AWR frame weights from per-frame progress keyed by (episode, frame) (the score the run wrote).

    Frames must be ordered by episode then frame, as a LeRobot dataset is.
    """
    values = np.array([progress.get((int(e), int(f)), np.nan) for e, f in zip(episode_index, frame_index)])
    weights, _ = run_weights(episode_index, values, settings)
    return Selection(f"awr(tau={settings.tau:g})", AWR, None, weights, tuple(int(e) for e in np.unique(episode_index)))
