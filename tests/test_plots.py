"""The plots: every accepted input shape draws, files get the format their name asks for."""
from __future__ import annotations

import io
import math

import numpy as np
import pytest
from PIL import Image

from gvl.plots import as_curve, plot_ranking, plot_roc, plot_values, plot_voc_histogram
from gvl.types import Prediction


def _png_size(data: bytes) -> tuple[int, int]:
    image = Image.open(io.BytesIO(data))
    assert image.format == "PNG"
    return image.size


def _frames(n: int) -> list[np.ndarray]:
    return [np.full((36, 64, 3), 10 * i, dtype=np.uint8) for i in range(n)]


def test_curve_from_prediction_row_and_arrays_agree():
    prediction = Prediction("ep", (0, 5, 9), (0.0, math.nan, 1.0), "partial", 1.0, "gvl", task="stack",
                            uncertainty=(0.1, 0.0, 0.1))
    from_prediction = as_curve(prediction)
    from_row = as_curve({"frame_indices": [0, 5, 9], "values": [0.0, None, 1.0], "uncertainty": [0.1, 0.0, 0.1],
                         "voc": 1.0, "task": "stack"})
    assert from_prediction.frame_indices == from_row.frame_indices == (0, 5, 9)
    assert from_prediction.uncertainty == from_row.uncertainty
    assert math.isnan(from_row.values[1]) and from_row.title == "stack"
    assert as_curve(([0, 1], [0.2, 0.4])).values == (0.2, 0.4)


def test_plot_values_with_and_without_thumbnails(tmp_path):
    curve = (list(range(0, 40, 2)), np.linspace(0, 1, 20).tolist())
    alone = plot_values(curve, None, tmp_path / "a.png")
    assert (tmp_path / "a.png").read_bytes() == alone
    strips = plot_values(curve, _frames(20), title="task with $dollars$ and <b>tags</b>")
    (w1, h1), (w2, h2) = _png_size(alone), _png_size(strips)
    assert w1 == w2 and h2 > h1  # the two thumbnail strips add height, not width


def test_plot_values_checks_alignment_and_handles_missing_values(tmp_path):
    with pytest.raises(ValueError, match="3 thumbnails for 2 frames"):
        plot_values(([0, 1], [0.0, 1.0]), _frames(3))
    # a failed prediction (every value missing) still draws, as do other file formats
    plot_values(([0, 4, 8], [None, None, None]), _frames(3), tmp_path / "f.pdf")
    assert (tmp_path / "f.pdf").read_bytes()[:4] == b"%PDF"
    plot_values(([0, 4, 8], [0.1, 0.5, 0.9]), None, tmp_path / "f.svg")
    # an episode that failed before sampling: no frames, no values, still a picture
    _png_size(plot_values({"frame_indices": [], "values": [], "uncertainty": None, "voc": None}, []))
    assert b"<svg" in (tmp_path / "f.svg").read_bytes()[:500]


def test_summary_plots_draw():
    _png_size(plot_voc_histogram([0.9, 0.2, -1.0, 0.5], [True, False, False, None], threshold=0.5))
    _png_size(plot_voc_histogram([0.9, 0.2], None))
    small = _png_size(plot_ranking(["a"], [0.5], [0.4], [0.6]))
    many = _png_size(plot_ranking([f"dataset_{i} $x" for i in range(20)], np.linspace(-0.2, 0.9, 20),
                                  np.linspace(-0.3, 0.8, 20), np.linspace(-0.1, 1.0, 20)))
    assert many[1] > small[1]  # one bar per dataset: the plot grows with the ranking
    _png_size(plot_roc([0, 0, 0.5, 1], [0, 0.5, 1, 1], auroc=0.875))
