"""Honest values when answers cover part of the frames (issue 10): re-asks merged per frame,
VOC only at enough coverage, and the applications count what they left out."""
from __future__ import annotations

import csv
import json
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gvl.cli import main
from gvl.method.merge import merge_answers
from tests.frames import frame_time, grey_episode
from tests.openai_server import ok, openai_server, query_frames  # noqa: F401

T = 12
OFFSETS = (0.0, 10.0, -5.0)  # attempt k answers each frame's truth plus OFFSETS[k]: attempts disagree


def shown(request) -> list[tuple[int, int]]:
    """(label, time index) of each query frame."""
    return [(label, frame_time(image, T)) for label, image in query_frames(request)]


class DroppingModel:
    """Answers a shuffled query but leaves frames out: frames 0, 4, 8 never (so no re-ask can
    complete the answer) and, per attempt, a rotating third of the others. Tasks containing
    "whole" are answered completely. Every value it gave is recorded per frame."""

    def __init__(self):
        self.given: dict[str, dict[int, list[float]]] = {}
        self.asked: dict[str, int] = {}

    def __call__(self, request):
        task = re.search(r"for the task of (.*?)\. ", "".join(p["text"] for p in request.user_parts
                                                               if p["type"] == "text"))[1]
        attempt = self.asked.get(task, 0)
        self.asked[task] = attempt + 1
        lines = []
        for label, t in shown(request):
            if "whole" not in task and (t % 4 == 0 or (t + attempt) % 3 == 0):
                continue
            value = round(min(100.0, max(0.0, 100 * t / (T - 1) + OFFSETS[attempt % 3])), 1)
            self.given.setdefault(task, {}).setdefault(t, []).append(value)
            lines.append(f"Frame {label}: Frame Description: step {t}, Task Completion Percentages: {value:.1f}%")
        return ok("\n".join(lines))


@pytest.fixture
def manifest(tmp_path):
    np.save(tmp_path / "a.npy", grey_episode(T))
    np.save(tmp_path / "b.npy", grey_episode(T))
    (tmp_path / "m.csv").write_text("path,task,success\na.npy,stack the cups whole,1\nb.npy,stack the cups,0\n")
    return tmp_path / "m.csv"


def score(manifest, server, out, *extra) -> list[dict]:
    assert main(["score", str(manifest), "--backend", "openai", "--model", "test-vlm", "--base-url",
                 server.base_url, "--output", str(out), "--num-frames", str(T), "--no-progress",
                 "--concurrency", "1", *extra]) == 0
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    return sorted(rows, key=lambda row: row["episode_index"])  # journaled as they finish


def test_reasks_merge_to_the_median_and_low_coverage_withholds_the_voc(manifest, openai_server, tmp_path, capsys):
    model = DroppingModel()
    openai_server.handler = model
    whole, dropped = score(manifest, openai_server, tmp_path / "run")
    assert whole["status"] == "ok" and whole["num_attempts"] == 1 and whole["voc"] == pytest.approx(1.0)
    assert dropped["num_attempts"] == 3  # frames 0, 4, 8 are never answered: every re-ask is spent
    given = model.given["stack the cups"]
    for t, value in enumerate(dropped["values"]):
        if t % 4 == 0:
            assert value is None and t not in given  # no attempt valued it: nothing is filled in
        else:  # the median of exactly the attempts that valued this frame (one or two of them)
            assert value == pytest.approx(float(np.median(given[t])) / 100)
            assert len(given[t]) in (1, 2)
    assert dropped["coverage"] == pytest.approx(9 / 12)
    assert dropped["status"] == "partial" and dropped["voc"] is None  # 0.75 < the default 0.8
    spread = dropped["uncertainty"]
    assert all((s is None) == (len(given.get(t, [])) < 2) for t, s in enumerate(spread))
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["low_coverage"] == 1 and summary["failed"] == 0 and summary["mean_voc"] == pytest.approx(1.0)

    capsys.readouterr()
    assert main(["rank", str(tmp_path / "run"), "-o", str(tmp_path / "rank.csv"), "--resamples", "200",
                 "--failed", "exclude"]) == 0
    (rank,) = csv.DictReader(open(tmp_path / "rank.csv"))
    assert (rank["episodes"], rank["scored"], rank["failed"], rank["low_coverage"]) == ("2", "1", "0", "1")
    assert main(["detect", str(tmp_path / "run"), "--output", str(tmp_path / "d.json")]) == 0
    assert "1 left out for low coverage" in capsys.readouterr().out
    detection = json.loads((tmp_path / "d.json").read_text())
    assert detection["episodes"] == 1 and detection["excluded_low_coverage"] == 1
    assert main(["filter", str(tmp_path / "run"), "--threshold", "0.5", "--output", str(tmp_path / "f.json")]) == 0
    kept = json.loads((tmp_path / "f.json").read_text())
    assert kept["episodes"] == [0] and kept["left_out_low_coverage"] == 1

    # the same answers, a lower bar: the VOC is reported over the frames that have values
    lenient = score(manifest, openai_server, tmp_path / "lenient", "--min-coverage", "0.7")[1]
    assert lenient["values"] == dropped["values"] and lenient["voc"] is not None and lenient["status"] == "partial"


finite = st.floats(0.0, 100.0, allow_nan=False)
answers = st.integers(1, 12).flatmap(lambda n: st.lists(
    st.lists(st.one_of(finite, st.just(math.nan)), min_size=n, max_size=n), min_size=1, max_size=5))


@settings(max_examples=60, deadline=None)
@given(answers, st.randoms(use_true_random=False))
def test_merge_is_the_median_of_the_answers_that_valued_each_frame(stack, random):
    merged = merge_answers(stack)
    for t, value in enumerate(merged.values):
        column = [a[t] for a in stack if not math.isnan(a[t])]
        assert merged.counts[t] == len(column)
        if not column:
            assert math.isnan(value)  # never filled in
        else:
            assert value == pytest.approx(float(np.median(column)))
            assert min(column) <= value <= max(column)
        if merged.spread is not None:
            assert math.isnan(merged.spread[t]) == (len(column) < 2)
    assert merged.coverage == sum(c > 0 for c in merged.counts) / len(merged.counts)
    shuffled = list(stack)
    random.shuffle(shuffled)
    assert merge_answers(shuffled).values == pytest.approx(merged.values, nan_ok=True)  # order of attempts is irrelevant


@settings(max_examples=40, deadline=None)
@given(st.lists(finite, min_size=1, max_size=12), st.integers(2, 4))
def test_one_answer_is_kept_as_is_and_agreeing_answers_have_no_spread(values, copies):
    single = merge_answers([values])
    assert single.values == tuple(values) and single.spread is None
    agreed = merge_answers([values] * copies)
    assert agreed.values == pytest.approx(values) and agreed.spread == pytest.approx([0.0] * len(values))
