"""Episodes prepared in worker processes: the same requests as threads make, and no episode lost if the pool breaks."""
from __future__ import annotations

import json
import logging
import os

import pyarrow.parquet as pq
import pytest

from gvl.cli import main
from gvl.runs.processes import ProcessPreparer
from gvl.runs.score import EpisodeWork
from gvl.scoring import PROCESSES_FROM, PROCESSES_FROM_CORES, process_preparer, score_settings
from gvl.settings import RunSettings, estimator_for, estimator_settings
from gvl.sources.datasets import open_dataset
from gvl.sources.lerobot_writer import EpisodeData, write_lerobot_dataset
from tests.frames import grey_episode
from tests.openai_server import openai_server  # noqa: F401
from tests.stand_in import T, stand_in


@pytest.fixture(scope="module")
def lerobot_set(tmp_path_factory):
    """Four H.264 episodes of a grey ramp (the stand-in reads each frame's time from its level)."""
    root = tmp_path_factory.mktemp("processes") / "set"
    episodes = (EpisodeData({"observation.images.top": grey_episode(T, 48, 64)}, task=f"task {i}") for i in range(4))
    return write_lerobot_dataset(root, episodes, fps=10, crf=18)


@pytest.mark.timeout(120)
def test_processes_send_exactly_what_threads_send(lerobot_set, tmp_path, openai_server, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    openai_server.handler = stand_in
    runs = {}
    for where in ("threads", "processes"):
        out, before = tmp_path / where, len(openai_server.requests)
        assert main(["score", str(lerobot_set), "--backend", "openai", "--model", "gpt-4o", "--base-url",
                     openai_server.base_url, "--num-frames", str(T), "--no-cache", "--no-progress",
                     "--prepare-in", where, "--output", str(out)]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["prepared_in"] == where and summary["failed"] == 0
        shown = sorted(tuple(r.images) for r in openai_server.requests[before:])  # each request's images, in order
        runs[where] = (shown, pq.read_table(out / "episodes.parquet").to_pylist())
    assert len(runs["threads"][0]) == 4 and runs["processes"][0] == runs["threads"][0]
    values = {w: sorted((r["episode_index"], r["voc"]) for r in rows) for w, (_, rows) in runs.items()}
    assert values["processes"] == values["threads"]
    assert all(voc > 0.9 for _, voc in values["threads"])  # the stand-in read the ramp: real frames were sent


def _crash(share: float):
    os._exit(3)  # a worker dying as a decoder crash would kill it


def test_a_broken_pool_prepares_in_this_process_and_loses_nothing(lerobot_set, caplog):
    dataset = open_dataset(lerobot_set)
    settings = estimator_settings("gvl", {"model": "openai:m", "base_url": "http://127.0.0.1:9/v1", "cache": False})
    work = EpisodeWork(dataset, estimator_for(settings, RunSettings(), 1.0, sending=False))
    with caplog.at_level(logging.WARNING, "gvl.runs.processes"), \
            ProcessPreparer(2, dataset.open_args, _crash, None, local=work.prepare) as prepare:
        prepared = [prepare(i) for i in range(4)]
        assert prepare.fell_back
    here = [work.prepare(i) for i in range(4)]
    assert [p.trajectory.id for p in prepared] == [h.trajectory.id for h in here]
    assert all(p.prepared.failed is None and p.prepared.query.images == h.prepared.query.images
               for p, h in zip(prepared, here))
    assert sum("in this process from now on" in r.getMessage() for r in caplog.records) == 1


@pytest.mark.parametrize("model, where, episodes, cores, expected", [
    ("openai:gpt-4o", "auto", PROCESSES_FROM, PROCESSES_FROM_CORES, True),
    ("openai:gpt-4o", "auto", PROCESSES_FROM - 1, 8, False),  # too few to pay for starting processes
    ("openai:gpt-4o", "auto", 1000, PROCESSES_FROM_CORES - 1, False),  # few cores: threads are as fast
    ("transformers:tiny/local", "auto", 1000, 8, False),  # a local model would load in every process
    ("openai:gpt-4o", "threads", 1000, 8, False),
    ("openai:gpt-4o", "processes", 1, 1, True),
])
def test_auto_prepares_in_processes_only_where_they_pay(model, where, episodes, cores, expected, monkeypatch):
    monkeypatch.setattr("gvl.runs.local.default_workers", lambda: cores)
    settings = score_settings("data", {"estimator": "gvl", "client": {"model": model}}, RunSettings(prepare_in=where))
    assert (process_preparer(settings, episodes) is not None) == expected


def test_a_sim_folder_reopens_with_its_labels_and_reference_goals(tmp_path):
    """A worker (process or Ray actor) must see the `gvl sim generate` folder, not the LeRobot set under it."""
    import numpy as np

    from gvl.sim.dataset import SimDataset
    from gvl.sources.datasets import reopen_dataset

    ramps = [grey_episode(T, 48, 64)[::-1] if i == 2 else grey_episode(T, 48, 64) for i in range(4)]
    write_lerobot_dataset(tmp_path / "sim", (EpisodeData({"observation.images.top": r}, task="reach") for r in ramps),
                          fps=10, crf=18)
    rows = [{"episode_index": i, "kind": "expert" if i < 2 else "noisy", "success": i != 2, "task": "reach",
             "seed": 10 + i} for i in range(4)]
    (tmp_path / "sim" / "manifest.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    dataset = SimDataset(tmp_path / "sim", episodes=[1, 2, 3], reference_goals=True)
    again = reopen_dataset(dataset.open_args)
    assert type(again) is SimDataset and again.indices == dataset.indices == [1, 2, 3]
    for index in dataset.indices:
        mine, theirs = dataset.episode(index), again.episode(index)
        assert theirs.metadata == mine.metadata and theirs.metadata["kind"] == rows[index]["kind"]
        assert np.array_equal(theirs.goal, mine.goal) and mine.metadata["goal_episode"] == (1 if index == 0 else 0)
    assert reopen_dataset(dataset.open_args, episodes=None).indices == [0, 1, 2, 3]
