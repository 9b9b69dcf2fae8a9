"""Which frames of an episode the model sees.

The paper subsamples every video to 30 frames so that datasets of different lengths and
frame rates are judged alike; the first frame doubles as the anchor of the prompt and the
last frame is where success shows, so both are always kept.
"""
from __future__ import annotations

import numpy as np

from gvl.errors import InputError


def sample_indices(total: int, n: int = 30) -> list[int]:
    """`n` evenly spaced, unique, sorted frame indices from `range(total)`, first and last included.

    An episode of at most `n` frames is used whole (no frame is repeated to pad it).
    `n == 1` keeps only the last frame: a single frame can only say where the episode
    ended, which is what success and progress depend on.
    """
    if total < 1:
        raise InputError(f"cannot sample frames from an episode of {total} frames")
    if n < 1:
        raise InputError(f"the number of frames to sample must be at least 1, got {n}")
    if total <= n:
        return list(range(total))
    if n == 1:
        return [total - 1]
    # With total > n the spacing exceeds one frame, so rounding never merges two indices.
    return [int(i) for i in np.linspace(0, total - 1, n).round()]
