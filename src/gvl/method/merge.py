"""Several answers about one trajectory's frames, merged into one value per frame (pure).

Every re-ask and every ensemble query shows the frames in a different shuffle, so two
attempts that give a frame the same value agree independently of where it was shown:
agreement is evidence, disagreement is uncertainty. The merged value of a frame is the
median of the attempts that valued it (robust to one wild answer), its spread their
standard deviation. A frame no attempt valued stays NaN: nothing is filled in.

A VOC over a few valued frames is not the episode's VOC (under truncated answers a
32-frame episode scored from 15 frames gave -0.12 where the whole answer gives 0.15), so
it is reported only when enough of the frames have values (`DEFAULT_MIN_COVERAGE`).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from gvl.errors import InputError

# Share of sampled frames that must have a value for a VOC to be reported. At 0.8 a
# 30-frame episode may miss up to 6 frames. Measured on the 12 recorded trajectories of
# the replay server with every answer cut in half and one attempt: 0.8 withheld all 12
# VOCs, 0.0 reported 8 of 12 off the recorded VOC by more than 0.02. With half the
# answers cut and 3 attempts, the merged re-asks recovered all 12 recorded VOCs exactly.
DEFAULT_MIN_COVERAGE = 0.8


@dataclass(frozen=True)
class Merged:
    """Per-frame merge of answers, time order.

    `values`: median over the answers that gave the frame a value, NaN where none did.
    `spread`: their standard deviation (NaN where only one answer valued the frame), or
    None when there was a single answer: one answer says nothing about disagreement.
    `counts`: how many answers valued each frame.
    """

    values: tuple[float, ...]
    spread: tuple[float, ...] | None
    counts: tuple[int, ...]

    @property
    def coverage(self) -> float:
        """Share of frames at least one answer valued."""
        return sum(c > 0 for c in self.counts) / len(self.counts) if self.counts else 0.0


def merge_answers(answers: Sequence[Sequence[float]]) -> Merged:
    """Merge answers (each one value per frame in time order, NaN for no value) frame by frame."""
    if not answers:
        raise InputError("nothing to merge: no answers")
    stack = np.asarray(answers, dtype=float)
    if stack.ndim != 2:
        raise InputError(f"answers must all give one value per frame, got shape {stack.shape}")
    counts = (~np.isnan(stack)).sum(axis=0)
    if len(stack) == 1:  # the common case (one answer, no re-ask) is its own median: numpy's nan-reductions cost ~1 ms
        return Merged(values=tuple(float(v) for v in stack[0]), spread=None, counts=tuple(int(c) for c in counts))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns stay NaN
        values = np.nanmedian(stack, axis=0)
        spread = np.where(counts >= 2, np.nanstd(stack, axis=0), np.nan)
    return Merged(
        values=tuple(float(v) for v in values),
        spread=tuple(float(s) for s in spread),
        counts=tuple(int(c) for c in counts),
    )
