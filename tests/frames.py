"""Synthetic episodes whose grey level encodes the frame index.

A scripted "model" in a test server can then read a frame's time index from the image
it was sent, so a test can check which frames an estimator showed, in which order. The
levels are far enough apart to survive JPEG.
"""
from __future__ import annotations

import io

import numpy as np
from PIL import Image

_DARKEST, _BRIGHTEST = 10, 245


def grey_episode(n: int, height: int = 32, width: int = 40) -> np.ndarray:
    """`n` uniform RGB frames, frame t at grey level linearly between darkest and brightest."""
    levels = np.linspace(_DARKEST, _BRIGHTEST, n).astype(np.uint8)
    return np.repeat(levels[:, None, None, None], height * width * 3, axis=1).reshape(n, height, width, 3)


def frame_time(image: bytes, n: int) -> int:
    """The time index of an encoded frame of a `grey_episode(n)`."""
    level = float(np.asarray(Image.open(io.BytesIO(image)).convert("L")).mean())
    return int(round((level - _DARKEST) / ((_BRIGHTEST - _DARKEST) / (n - 1))))
