"""GVL end to end over the replay server: real frames, recorded real Gemini answers.

The replay server answers each image with the value Gemini gave the nearest recorded
frame, so after un-shuffling our values must reproduce the recorded VOC exactly — any
mis-alignment of labels, frames or permutations shows up as a different VOC.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from gvl.cli import main
from gvl.client import Client, RetryPolicy
from gvl.cache import ResponseCache
from gvl.backends.openai import OpenAIBackend
from gvl.estimators.gvl import GVL
from gvl.sources import load_trajectory

from tests.conftest import shared_path
from tests.gvl_site import load_recorded, recorded_files

pytestmark = pytest.mark.shared


@pytest.fixture(scope="module")
def recordings():
    return [load_recorded(p) for p in recorded_files(shared_path("data", "gvl_site"))]


@pytest.fixture(scope="module")
def exported(recordings, tmp_path_factory):
    root = tmp_path_factory.mktemp("gvl_site")
    return {r.name: r.export(root / r.name) for r in recordings}


def test_predict_reproduces_recorded_voc(recordings, exported, replay, tmp_path):
    for rec in recordings:
        out = tmp_path / f"{rec.name}.json"
        code = main([
            "predict", str(exported[rec.name]), "--task", rec.task, "--backend", "openai",
            "--model", "replay-gemini", "--base-url", replay.base_url, "--num-frames", str(len(rec.frames)),
            "--output", str(out),
        ])
        result = json.loads(out.read_text())
        assert code == 0, result
        assert result["status"] == "ok"
        assert result["frame_indices"] == list(range(len(rec.frames)))
        assert result["voc"] == pytest.approx(rec.voc, abs=0.02), rec.name
        assert [round(v * 100) for v in result["values"]] == [round(v) for v in rec.values]


def test_cli_exit_codes_and_output_fields(recordings, exported, replay, tmp_path):
    rec = recordings[0]
    out = tmp_path / "p.json"
    done = subprocess.run(
        [sys.executable, "-m", "gvl", "predict", str(exported[rec.name]), "--task", "close the laptop",
         "--model", "openai:replay", "--base-url", replay.base_url, "--output", str(out), "--plot",
         str(tmp_path / "p.png")], capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(out.read_text())
    for key in ("source", "task", "model", "frame_indices", "values", "voc", "status", "attempts", "usage"):
        assert key in result
    assert result["usage"]["input_tokens"] > 0
    assert (tmp_path / "p.png").stat().st_size > 10_000
    missing = subprocess.run([sys.executable, "-m", "gvl", "predict", str(tmp_path / "nope.mp4"), "--task", "x",
                              "--model", "openai:replay", "--base-url", replay.base_url],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode != 0
    assert "nope.mp4" in missing.stderr and len(missing.stderr.strip().splitlines()) == 1


def _estimator(base_url: str, cache_dir) -> GVL:
    backend = OpenAIBackend("replay-gemini", base_url=base_url, api_key="sk-test-secret-000")
    client = Client(backend, cache=ResponseCache(cache_dir / "responses.sqlite"),
                    retry=RetryPolicy(max_attempts=8, base_delay=0.01, max_delay=0.05))
    return GVL(client, num_frames=64, answer_attempts=4)


def test_faults_are_survived_and_values_stay_with_their_frames(recordings, exported, replay_factory, tmp_path):
    server = replay_factory("--faults", "429:0.2,500:0.1,dropframe:0.1,refuse:0.05,truncate:0.05", "--seed", "3")
    gvl = _estimator(server.base_url, tmp_path)
    outcomes: dict[str, int] = {}
    for rec in recordings:
        prediction = gvl.predict(load_trajectory(exported[rec.name], task=rec.task))
        assert prediction.status in ("ok", "partial", "refused", "unparseable")
        assert [a.number for a in prediction.attempts] == list(range(1, len(prediction.attempts) + 1))
        for attempt in prediction.attempts:
            outcomes[attempt.outcome] = outcomes.get(attempt.outcome, 0) + 1
        answered = [a for a in prediction.attempts if a.outcome in ("ok", "partial", "refused", "unparseable")]
        assert answered, "every prediction got at least one answer"
        assert answered[-1].outcome == prediction.status or prediction.status in ("ok", "partial")
        for index, value in zip(prediction.frame_indices, prediction.values):
            if not math.isnan(value):  # a value, when given, is the one recorded for that very frame
                assert round(value * 100) == round(rec.values[index]), (rec.name, index)
    faults = server.stats()["faults"]
    assert outcomes.get("rate_limited", 0) == faults.get("429", 0)
    assert outcomes.get("server_error", 0) == faults.get("500", 0)
    assert outcomes.get("refused", 0) == faults.get("refuse", 0)
    assert sum(outcomes.values()) == server.stats()["requests"]


def test_second_identical_run_makes_no_request(recordings, exported, replay_factory, tmp_path):
    server = replay_factory()
    first = [_estimator(server.base_url, tmp_path).predict(load_trajectory(exported[r.name], task=r.task))
             for r in recordings]
    asked = server.stats()["requests"]
    assert asked == len(recordings)
    second = [_estimator(server.base_url, tmp_path).predict(load_trajectory(exported[r.name], task=r.task))
              for r in recordings]
    assert server.stats()["requests"] == asked
    assert all(a.cached for p in second for a in p.attempts)
    assert [p.values for p in first] == [p.values for p in second]
