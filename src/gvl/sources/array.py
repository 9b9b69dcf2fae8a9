"""Frames already in memory: a (T, H, W, 3) uint8 array, e.g. from a simulator or a dataset loader."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from gvl.errors import InputError
from gvl.sources.indices import checked_indices


def checked_rgb(array: np.ndarray, name: str, ndim: int) -> np.ndarray:
    """`array` if it is RGB uint8 with `ndim` dimensions, else an InputError saying what is wrong.

    Converting silently (floats in 0-1, grayscale) would guess the caller's convention;
    saying what was expected is cheaper than a wrong value curve.
    """
    shape = "(T, H, W, 3)" if ndim == 4 else "(H, W, 3)"
    if not isinstance(array, np.ndarray):
        raise InputError(f"{name}: expected a numpy array of shape {shape}, got {type(array).__name__}")
    if array.ndim != ndim or array.shape[-1] != 3:
        raise InputError(f"{name}: expected shape {shape} (RGB), got {array.shape}")
    if array.dtype != np.uint8:
        raise InputError(
            f"{name}: expected dtype uint8 (0-255), got {array.dtype}; "
            "for floats in 0-1 pass (array * 255).round().astype(np.uint8)"
        )
    return array


class ArrayFrames:
    """A frame source over an in-memory array; `read` returns copies so callers cannot
    change the trajectory by editing a frame."""

    def __init__(self, frames: np.ndarray, name: str = "array"):
        self.name = name
        self.frames = checked_rgb(frames, name, ndim=4)
        if len(self.frames) == 0:
            raise InputError(f"{name}: the array has zero frames")

    def __len__(self) -> int:
        return len(self.frames)

    def read(self, indices: Sequence[int]) -> list[np.ndarray]:
        return [self.frames[i].copy() for i in checked_indices(indices, len(self), self.name)]

    def __repr__(self) -> str:
        return f"ArrayFrames({self.name!r}, shape={self.frames.shape})"
