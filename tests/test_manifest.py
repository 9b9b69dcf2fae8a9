"""Manifests (CSV, JSONL): path, task, optional success label and dataset name."""
from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from gvl.errors import InputError
from gvl.sources.datasets import open_dataset
from gvl.sources.manifest import parse_success


def image_folder(folder, shade, count=4):
    folder.mkdir(parents=True)
    for t in range(count):
        Image.fromarray(np.full((16, 16, 3), shade + t, np.uint8)).save(folder / f"frame_{t}.png")
    return folder


def test_csv_manifest(tmp_path):
    image_folder(tmp_path / "a", 10)
    image_folder(tmp_path / "b", 100, count=6)
    (tmp_path / "runs.csv").write_text("path,task,success,dataset\na,open the drawer,yes,ours\nb,close it,0,theirs\n")
    dataset = open_dataset(tmp_path / "runs.csv")
    first, second = list(dataset)
    assert (len(first), first.task, first.metadata["success"], first.metadata["dataset"]) == (4, "open the drawer", True, "ours")
    assert (len(second), second.metadata["success"], second.metadata["episode_index"]) == (6, False, 1)
    assert second.frames.read([5])[0][0, 0, 0] == 105


def test_jsonl_manifest_with_absolute_paths_and_no_labels(tmp_path):
    folder = image_folder(tmp_path / "x" / "ep", 0)
    manifest = tmp_path / "m.jsonl"
    manifest.write_text(json.dumps({"path": str(folder), "task": "stack"}) + "\n\n")
    trajectory = open_dataset(manifest).episode(0)
    assert trajectory.task == "stack" and trajectory.metadata["success"] is None


def test_manifest_errors_name_the_row(tmp_path):
    (tmp_path / "missing.csv").write_text("path,task\nnowhere,t\n")
    with pytest.raises(InputError, match="row 0: nowhere does not exist"):
        open_dataset(tmp_path / "missing.csv")
    image_folder(tmp_path / "a", 0)
    (tmp_path / "label.csv").write_text("path,task,success\na,t,maybe\n")
    with pytest.raises(InputError, match="line 2"):
        open_dataset(tmp_path / "label.csv")
    (tmp_path / "fps.csv").write_text("path,task,fps\na,t,fast\n")
    with pytest.raises(InputError, match="line 2: fps 'fast'"):
        open_dataset(tmp_path / "fps.csv")
    (tmp_path / "nopath.jsonl").write_text('{"task": "t"}\n')
    with pytest.raises(InputError, match="no `path`"):
        open_dataset(tmp_path / "nopath.jsonl")


@pytest.mark.parametrize("value, expected", [("True", True), ("1", True), ("no", False), ("", None), (None, None), (False, False)])
def test_success_labels(value, expected):
    assert parse_success(value, "here") is expected
