"""RLDS/TFDS builder folders, behind the optional `rlds` extra (TensorFlow is large).

Without tensorflow-datasets the reader must fail with a message naming the extra; with
it, a builder folder written by TFDS is read back (skipped here when TFDS is absent).
"""
from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from gvl.errors import InputError
from gvl.sources.datasets import open_dataset

HAVE_TFDS = importlib.util.find_spec("tensorflow_datasets") is not None and importlib.util.find_spec("tensorflow") is not None


@pytest.mark.skipif(HAVE_TFDS, reason="tensorflow-datasets is installed")
def test_missing_extra_is_named(tmp_path):
    (tmp_path / "dataset_info.json").write_text(json.dumps({"name": "x"}))
    with pytest.raises(InputError, match=r"gvl\[rlds\]"):
        open_dataset(tmp_path)


@pytest.mark.skipif(not HAVE_TFDS, reason="needs the rlds extra (tensorflow-datasets, tensorflow)")
def test_rlds_builder_folder_round_trip(tmp_path):
    import tensorflow_datasets as tfds

    features = tfds.features.FeaturesDict({"steps": tfds.features.Dataset({
        "observation": tfds.features.FeaturesDict({"image": tfds.features.Image(shape=(16, 16, 3))}),
        "language_instruction": tfds.features.Text(),
    })})

    def episode(i, n):
        frames = np.zeros((n, 16, 16, 3), np.uint8)
        frames[..., 0] = (np.arange(n) * 20)[:, None, None]
        frames[..., 1] = i * 50
        return {"steps": [{"observation": {"image": f}, "language_instruction": f"task {i}"} for f in frames]}

    builder = tfds.dataset_builders.store_as_tfds_dataset(
        name="toy_rlds", version="1.0.0", features=features,
        split_datasets={"train": [episode(0, 3), episode(1, 5)]}, config=None, data_dir=tmp_path)
    dataset = open_dataset(builder.data_path)
    assert len(dataset) == 2
    trajectory = dataset.episode(1)
    assert len(trajectory) == 5 and trajectory.task == "task 1"
    frame = trajectory.frames.read([4])[0]
    assert abs(frame[..., 0].mean() - 80) < 3 and abs(frame[..., 1].mean() - 50) < 3
