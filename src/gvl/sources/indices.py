"""One rule for frame indices, shared by every frame source.

Sources differ in how they fetch a frame, not in which indices they accept, so the check
lives here once: integer indices in 0..len-1, duplicates allowed, order kept.
"""
from __future__ import annotations

import operator
from typing import Sequence


def checked_indices(indices: Sequence[int], length: int, source: object) -> list[int]:
    """The indices as plain ints; IndexError naming `source` for one out of range.

    Negative indices are refused rather than counted from the end: a sampler that
    produced one has a bug, and silently reading the last frame would hide it.
    """
    checked = [operator.index(i) for i in indices]
    for i in checked:
        if not 0 <= i < length:
            raise IndexError(f"{source}: frame index {i} is out of range (it has {length} frames)")
    return checked
