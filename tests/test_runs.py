"""The run directory, the LeRobot score format and the orchestration, with a test estimator.

The estimator here is a deterministic double at the `Estimator` seam (progress = t/T,
except where told to fail), so the orchestration's own guarantees — every episode
exactly once, failures recorded, bounded in-flight work, resume — are checked without a
model. End-to-end runs over the real GVL estimator are in test_score_cli.py.
"""
from __future__ import annotations

import json
import math
import threading
import time
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings, strategies as st

from gvl.errors import InputError
from gvl.runs import scores as fs
from gvl.runs.local import run_pipelined
from gvl.runs.score import score_episodes
from gvl.runs.score_target import target_for
from gvl.runs.rows import EpisodeRow
from gvl.runs.store import RunStore, read_rows
from gvl.sources.array import ArrayFrames
from gvl.sources.episodes import EpisodeDataset
from gvl.types import Attempt, Prediction, Trajectory, Usage

LENGTHS = [3, 8, 5, 1, 12, 6]


class ArrayDataset(EpisodeDataset):
    """Episodes of solid frames; episode `broken` cannot be opened."""

    name, source = "arrays", "memory"

    def __init__(self, lengths=LENGTHS, broken: int | None = None, episodes=None):
        self.lengths, self.broken = lengths, broken
        super().__init__(range(len(lengths)), episodes, {})

    def episode(self, index: int) -> Trajectory:
        if index == self.broken:
            raise InputError(f"episode {index}: file is corrupt")
        frames = np.full((self.lengths[index], 4, 4, 3), index, np.uint8)
        return Trajectory(f"arrays/{index}", ArrayFrames(frames), task=f"task {index}", fps=5.0,
                          metadata={"episode_index": index, "dataset": "arrays", "source": "memory"})


class LinearEstimator:
    """Progress t/T at up to 4 sampled frames; raises on `explode`; counts calls and concurrency."""

    name = "linear"
    model = "none"

    def __init__(self, explode: int | None = None, delay: float = 0.0):
        self.explode, self.delay = explode, delay
        self.calls: list[int] = []
        self.active = self.peak = 0
        self.lock = threading.Lock()

    def predict(self, trajectory, examples=()):
        index = trajectory.metadata["episode_index"]
        with self.lock:
            self.calls.append(index)
            self.active += 1
            self.peak = max(self.peak, self.active)
        try:
            time.sleep(self.delay)
            if index == self.explode:
                raise RuntimeError("decoder crashed")
            n = len(trajectory)
            frames = tuple(sorted({round(k * (n - 1) / 3) for k in range(4)}))
            values = tuple(f / max(1, n - 1) for f in frames)
            return Prediction(trajectory.id, frames, values, "ok", 1.0 if n > 1 else None, self.name, self.model,
                              trajectory.task, (Attempt(1, "ok", seconds=0.01, usage=Usage(10, 5)),), Usage(10, 5),
                              0.001, num_frames_total=n)
        finally:
            with self.lock:
                self.active -= 1


def run(tmp_path, dataset=None, estimator=None, **options):
    estimator = estimator or LinearEstimator()
    dataset = dataset or ArrayDataset()
    config = {"source": "memory", "estimator": "linear"}
    store = RunStore(tmp_path / "run", config, identity=("source",))
    try:
        summary = score_episodes(dataset, lambda share: estimator, store, score=target_for(dataset, store.root, config),
                                 **options)
    finally:
        store.close()
    return summary, estimator


# --------------------------------------------------------------------------- frame signals


@given(st.integers(1, 200), st.data())
def test_interpolation_keeps_sampled_values_and_bounds(n, data):
    frames = sorted(data.draw(st.sets(st.integers(0, n - 1), min_size=1)))
    values = data.draw(st.lists(st.floats(0, 1), min_size=len(frames), max_size=len(frames)))
    out = fs.interpolate_to_frames(frames, values, n)
    assert out.shape == (n,)
    np.testing.assert_allclose(out[frames], values)
    assert out.min() >= min(values) - 1e-12 and out.max() <= max(values) + 1e-12


def test_interpolation_without_values_is_nan():
    assert np.isnan(fs.interpolate_to_frames([0, 2], [None, math.nan], 3)).all()


IDENTITY = {"lerobot_version": None, "repo_id": "user/ds", "revision": None, "total_episodes": 3, "total_frames": 14}


def signals_file(tmp_path, offsets=(0, 10)):
    tables = [fs.episode_table(e, off, {fs.PROGRESS: np.linspace(0, 1, 4)}) for e, off in zip((0, 2), offsets)]
    info = fs.score_info({"producer": "test"}, {fs.PROGRESS: fs.GVL_PROGRESS})
    return fs.write_score(tmp_path / "s.parquet", IDENTITY, info, tables)


def test_written_file_validates_and_carries_the_metadata(tmp_path):
    path = signals_file(tmp_path)
    table = fs.read_score(path)
    meta = table.schema.metadata
    assert meta[b"lerobot.scores.format"] == b"lerobot.scores"
    assert meta[b"lerobot.scores.schema_version"] == b"1"
    assert json.loads(meta[b"lerobot.scores.dataset"]) == IDENTITY
    info = json.loads(meta[b"lerobot.scores.info"])
    assert info["provenance"] == {"producer": "test"}
    assert info["signals"]["gvl.progress"] == {"description": fs.GVL_PROGRESS.description, "greater_is_better": True,
                                               "bounds": [0.0, 1.0], "unit": None, "allow_nan": True, "labels": None}
    assert table.column_names == ["index", "episode_index", "frame_index", "gvl.progress"]
    assert table["index"].to_pylist() == [0, 1, 2, 3, 10, 11, 12, 13]
    assert all(pa.types.is_int64(table[c].type) for c in fs.RESERVED_COLUMNS)
    assert pq.ParquetFile(path).num_row_groups == 2  # one per episode, as LeRobot's merge_scores needs


def test_episode_signals_mark_sampled_frames_and_interpolate_the_spread():
    row = EpisodeRow(episode_index=0, status="ok", num_frames_total=5, frame_indices=(0, 2, 4), values=(0.0, None, 1.0),
                     uncertainty=(0.1, 0.3, 0.1))
    signals = fs.episode_signals(row, spread=True)
    np.testing.assert_allclose(signals[fs.PROGRESS], [0.0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(signals[fs.SPREAD], [0.1, 0.2, 0.3, 0.2, 0.1])
    assert signals[fs.SAMPLED].tolist() == [True, False, False, False, True]  # frame 2 was shown, not answered
    assert set(fs.episode_signals(row, spread=False)) == {fs.PROGRESS, fs.SAMPLED}


def _with_info(t, change):
    info = json.loads(t.schema.metadata[fs.INFO_KEY])
    change(info)
    return t.replace_schema_metadata({**t.schema.metadata, fs.INFO_KEY: json.dumps(info).encode()})


BREAKAGES = {
    "format": lambda t: t.replace_schema_metadata({**t.schema.metadata, fs.FORMAT_KEY: b"lerobot.frame_signals"}),
    "schema version": lambda t: t.replace_schema_metadata({**t.schema.metadata, fs.SCHEMA_VERSION_KEY: b"2"}),
    "metadata malformed": lambda t: t.replace_schema_metadata({**t.schema.metadata, fs.DATASET_KEY: b"{}"}),
    "missing columns": lambda t: t.drop_columns(["frame_index"]),
    "differ from descriptors": lambda t: t.append_column("extra", pa.array(np.zeros(t.num_rows))),
    "non-null int64": lambda t: t.set_column(0, "index", t["index"].cast(pa.int32())),
    "ordered by episode_index": lambda t: t.set_column(1, "episode_index", pa.array(np.r_[[0] * 2, [2] * 4, [0] * 2])),
    "outside its bounds": lambda t: t.set_column(3, "gvl.progress", pa.array(np.full(t.num_rows, 2.0))),
    "does not allow": lambda t: _with_info(t.set_column(3, "gvl.progress", pa.array(np.full(t.num_rows, np.nan))),
                                           lambda i: i["signals"]["gvl.progress"].update(allow_nan=False)),
    "disagree": lambda t: t.set_column(2, "frame_index", pa.array(np.r_[0, 1, 2, 3, 0, 2, 3, 4].astype(np.int64))),
}


@pytest.mark.parametrize("rule", sorted(BREAKAGES))
def test_validator_rejects_each_broken_rule(tmp_path, rule):
    table = pq.read_table(signals_file(tmp_path))
    fs.validate_score(table)
    with pytest.raises(InputError, match=rule):
        fs.validate_score(BREAKAGES[rule](table))


def test_add_signal_keeps_the_rows_and_the_contract(tmp_path):
    path = signals_file(tmp_path)
    weights = fs.SignalDescriptor("AWR weight", greater_is_better=True, bounds=(0.0, 20.0))
    out = fs.add_signal(path, "awr_weight", np.arange(8, dtype=np.float64), weights, output=tmp_path / "w.parquet",
                        provenance={"beta": 1.0})
    table = fs.read_score(out)
    assert table.column_names == ["index", "episode_index", "frame_index", "awr_weight", "gvl.progress"]
    assert table["awr_weight"].to_pylist() == list(range(8))
    assert json.loads(table.schema.metadata[fs.INFO_KEY])["derived"]["awr_weight"] == {"beta": 1.0}
    assert fs.descriptors(table.schema)["awr_weight"] == weights
    assert json.loads(table.schema.metadata[fs.DATASET_KEY]) == IDENTITY
    assert pq.ParquetFile(out).num_row_groups == 2
    with pytest.raises(InputError, match="3 values for 8 rows"):
        fs.add_signal(path, "x", np.zeros(3), weights)


# --------------------------------------------------------------------------- the run directory


def test_store_cuts_a_torn_line_and_refuses_other_settings(tmp_path):
    store = RunStore(tmp_path / "r", {"source": "a"}, identity=("source",))
    store.append(EpisodeRow(episode_index=3, status="ok"))
    store.close()
    with open(tmp_path / "r" / "episodes.jsonl", "ab") as f:
        f.write(b'{"episode_index": 4, "sta')  # kill -9 mid-write
    store = RunStore(tmp_path / "r", {"source": "a"}, identity=("source",))
    assert store.finished == {3}
    store.append(EpisodeRow(episode_index=4, status="ok"))
    store.close()
    assert [r.episode_index for r in read_rows(tmp_path / "r")] == [3, 4]
    with pytest.raises(InputError, match="source"):
        RunStore(tmp_path / "r", {"source": "b"}, identity=("source",))


def test_non_finite_numbers_are_journaled_as_null(tmp_path):

    trajectory = Trajectory("t", ArrayFrames(np.zeros((2, 4, 4, 3), np.uint8)), metadata={"episode_index": 0})
    prediction = Prediction("t", (0, 1), (0.0, math.nan), "ok", math.inf, "e", cost=math.nan,
                            success_probability=math.nan)
    row = EpisodeRow.from_prediction(trajectory, prediction)
    assert (row.voc, row.cost, row.success_probability, row.values) == (None, None, None, (0.0, None))
    store = RunStore(tmp_path / "r", {})
    store.append(row)  # strict JSON: a NaN left in would raise here and stop the batch
    store.close()
    assert list(read_rows(tmp_path / "r"))[0].success_probability is None


def test_a_damaged_journal_line_is_named_not_cut(tmp_path):
    store = RunStore(tmp_path / "r", {"source": "a"})
    for index in range(3):
        store.append(EpisodeRow(episode_index=index, status="ok"))
    store.close()
    journal = tmp_path / "r" / "episodes.jsonl"
    lines = journal.read_bytes().splitlines(keepends=True)
    damaged = lines[0] + b"{not json\n" + lines[2]
    journal.write_bytes(damaged)
    for open_it in (lambda: RunStore(tmp_path / "r", {"source": "a"}), lambda: list(read_rows(tmp_path / "r"))):
        with pytest.raises(InputError, match="episodes.jsonl line 2"):
            open_it()
    assert journal.read_bytes() == damaged  # nothing after the damage was dropped


def test_score_writes_every_output_and_records_failures(tmp_path):
    summary, estimator = run(tmp_path, ArrayDataset(broken=2), LinearEstimator(explode=4), concurrency=3)
    rows = pq.read_table(tmp_path / "run" / "episodes.parquet").to_pylist()
    assert [r["episode_index"] for r in rows] == list(range(len(LENGTHS)))
    by_index = {r["episode_index"]: r for r in rows}
    assert by_index[2]["status"] == "error" and "corrupt" in by_index[2]["error"]
    assert by_index[4]["status"] == "error" and "decoder crashed" in by_index[4]["error"]
    assert by_index[1]["status"] == "ok" and by_index[1]["attempts"][0]["outcome"] == "ok"
    assert by_index[1]["frame_indices"] == [0, 2, 5, 7] and by_index[1]["num_frames_total"] == 8
    assert summary["episodes"] == 6 and summary["failed"] == 2 and summary["statuses"] == {"error": 2, "ok": 4}
    assert summary["input_tokens"] == 40 and summary["cost"] == pytest.approx(0.004)
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["failed"] == 2

    assert summary["score"]["path"] == str((tmp_path / "run" / "scores" / "gvl.parquet").resolve())
    table = fs.read_score(summary["score"]["path"])
    # the broken episode has no frames; the crashed one has all its frames, NaN
    assert sorted(set(table["episode_index"].to_pylist())) == [0, 1, 3, 4, 5]
    progress = table.filter(pa.compute.equal(table["episode_index"], 1))["gvl.progress"].to_numpy()
    np.testing.assert_allclose(progress, np.arange(8) / 7)
    sampled = table.filter(pa.compute.equal(table["episode_index"], 1))["gvl.sampled"].to_pylist()
    assert [i for i, s in enumerate(sampled) if s] == [0, 2, 5, 7]
    crashed = table.filter(pa.compute.equal(table["episode_index"], 4))["gvl.progress"].to_numpy()
    assert len(crashed) == 12 and np.isnan(crashed).all()
    assert table["index"].to_pylist() == list(range(3 + 8 + 1 + 12 + 6))


def test_resume_scores_only_unfinished_episodes(tmp_path):
    first = LinearEstimator()
    store = RunStore(tmp_path / "run", {"source": "memory"})
    score_episodes(ArrayDataset(episodes="0:3"), lambda share: first, store)
    store.close()
    summary, second = run(tmp_path)
    assert sorted(first.calls) == [0, 1, 2] and sorted(second.calls) == [3, 4, 5]
    assert summary["resumed_from"] == 3 and summary["scored_now"] == 3 and summary["episodes"] == 6
    lines = (tmp_path / "run" / "episodes.jsonl").read_text().splitlines()
    assert sorted(json.loads(line)["episode_index"] for line in lines) == list(range(6))


def test_the_pipe_is_bounded_and_pulls_items_lazily():
    """At most `concurrency` finishing and `prefetch` more taken: memory is flat in the items' number."""
    pulled = []

    def items():
        for i in range(40):
            pulled.append(i)
            yield i

    active, peak, done, lock = [0], [0], [0], threading.Lock()

    def finish(i):
        with lock:
            active[0] += 1
            peak[0] = max(peak[0], active[0])
            assert len(pulled) <= done[0] + 5 + 3  # taken = finished + asking + prefetched
        time.sleep(0.005)
        with lock:
            active[0] -= 1
            done[0] += 1
        return i

    assert sorted(run_pipelined(items(), lambda i: i, finish, concurrency=5, prefetch=3)) == list(range(40))
    assert peak[0] == 5


def test_episodes_are_prepared_while_the_slots_wait_on_the_network():
    """Preparation (CPU) runs ahead of the slots: each slot's next episode is ready when its answer arrives.

    Two slots, 0.1 s to prepare and 0.2 s to answer: one step per slot would take
    8 x 0.3 / 2 = 1.2 s; the pipe hides the preparation behind the answers (~0.9 s).
    """
    prepared_before_asked = []

    def prepare(i):
        time.sleep(0.1)
        return i, time.monotonic()

    def finish(item):
        i, ready = item
        prepared_before_asked.append(time.monotonic() - ready)
        time.sleep(0.2)
        return i

    started = time.monotonic()
    assert sorted(run_pipelined(range(8), prepare, finish, concurrency=2, prefetch=2, workers=2)) == list(range(8))
    wall = time.monotonic() - started
    assert wall < 1.1, wall
    assert sum(w > 0.05 for w in prepared_before_asked) >= 4  # most episodes waited, prepared, for a slot


@pytest.mark.timeout(120)  # a pipe that loses a wake-up hangs
@settings(max_examples=60, deadline=None)
@given(st.integers(0, 12), st.integers(1, 5), st.integers(0, 4), st.integers(1, 3), st.randoms(use_true_random=False))
def test_the_pipe_gives_every_item_once_and_at_one_slot_in_order(n, concurrency, prefetch, workers, random):
    """Whatever the sizes and however long each step takes: every result once, the pipe ends, and
    one slot asks in the items' order (threads prepare out of order)."""
    delays = [(random.random() * 0.002, random.random() * 0.002) for _ in range(n)]

    def prepare(i):
        time.sleep(delays[i][0])
        return i

    def finish(i):
        time.sleep(delays[i][1])
        return i

    results = list(run_pipelined(range(n), prepare, finish, concurrency=concurrency, prefetch=prefetch,
                                 workers=workers))
    assert sorted(results) == list(range(n))
    if concurrency == 1:
        assert results == list(range(n))


@pytest.mark.parametrize("where", ["prepare", "finish"])
def test_an_error_in_either_step_reaches_the_caller_and_starts_nothing_more(where):
    """A bug that raises (the steps record failures, so only a bug does) is raised to the caller,
    never lost behind the slots stopping, whichever thread meets it first."""
    for _ in range(20):  # the race between the error and the slots' ends, many times
        started = []

        def step(i, name):
            started.append((name, i))
            if name == where and i == 3:
                raise RuntimeError(f"{name} broke on {i}")
            return i

        with pytest.raises(RuntimeError, match=f"{where} broke on 3"):
            list(run_pipelined(range(40), lambda i: step(i, "prepare"), lambda i: step(i, "finish"),
                               concurrency=8, prefetch=0))
        assert len(started) < 2 * 40  # it stopped: not every item went through


def test_a_slot_goes_on_to_its_next_episode_without_waiting_for_the_caller():
    """The caller journals each result in its own time; a slot whose answer arrived takes the next
    prepared episode at once (a dispatcher that refilled slots between results left them idle)."""
    gaps, last_end, lock = [], {}, threading.Lock()

    def finish(i):
        me = threading.get_ident()
        with lock:
            if me in last_end:
                gaps.append(time.monotonic() - last_end[me])
        time.sleep(0.02)
        with lock:
            last_end[me] = time.monotonic()
        return i

    results = []
    for result in run_pipelined(range(12), lambda i: i, finish, concurrency=2, prefetch=10):
        time.sleep(0.05)  # a slow caller
        results.append(result)
    assert sorted(results) == list(range(12))
    assert len(gaps) == 10 and max(gaps) < 0.03, gaps  # the caller takes 0.05 s a result


def test_without_prefetch_an_episode_is_taken_only_for_a_free_slot():
    taken, lock = [], threading.Lock()
    in_hand = []

    def prepare(i):
        with lock:
            taken.append(i)
        return i

    def finish(i):
        with lock:
            in_hand.append(len(taken) - len(in_hand))
        time.sleep(0.01)
        return i

    assert sorted(run_pipelined(range(20), prepare, finish, concurrency=3, prefetch=0)) == list(range(20))
    assert max(in_hand) <= 3


def test_threads_overlap_slow_requests(tmp_path):
    dataset = ArrayDataset(lengths=[4] * 16)
    started = time.monotonic()
    _, estimator = run(tmp_path, dataset, LinearEstimator(delay=0.2), concurrency=8)
    assert estimator.peak == 8
    assert time.monotonic() - started < 0.2 * 16 / 2  # sequential would take 3.2 s


def test_retry_failed_redoes_only_error_rows_and_keeps_one_row_each(tmp_path):
    run(tmp_path, ArrayDataset(broken=2), LinearEstimator(explode=4))
    store = RunStore(tmp_path / "run", {"source": "memory"})
    assert store.errors == {2, 4}
    again, dataset = LinearEstimator(), ArrayDataset()
    try:
        summary = score_episodes(dataset, lambda share: again, store, retry_failed=True,
                                 score=target_for(dataset, store.root, {"source": "memory", "estimator": "linear"}))
    finally:
        store.close()
    assert sorted(again.calls) == [2, 4]
    assert summary["statuses"] == {"ok": 6}
    rows = pq.read_table(tmp_path / "run" / "episodes.parquet").to_pylist()
    assert [r["episode_index"] for r in rows] == list(range(6))
    assert [r.episode_index for r in read_rows(tmp_path / "run")] == list(range(6))
    assert len((tmp_path / "run" / "episodes.jsonl").read_text().splitlines()) == 8  # the journal keeps history
    fs.read_score(tmp_path / "run" / "scores" / "gvl.parquet")


class FolderDataset(ArrayDataset):
    """As a local LeRobot v2.1 folder looks to the score target: a root and its info.json."""

    def __init__(self, root, **options):
        super().__init__(**options)
        self.root = root
        self.info = SimpleNamespace(codebase_version="v2.1", total_episodes=len(self.lengths),
                                    total_frames=sum(self.lengths))


def test_the_score_goes_beside_a_lerobot_folder_and_other_settings_are_refused_before_scoring(tmp_path):
    dataset = FolderDataset(tmp_path / "user" / "ds")
    summary, _ = run(tmp_path, dataset)
    path = tmp_path / "user" / "ds" / "scores" / "gvl.parquet"
    assert summary["score"]["path"] == str(path.resolve())
    assert json.loads(pq.read_schema(path).metadata[fs.DATASET_KEY])["repo_id"] == "user/ds"
    other, settings = LinearEstimator(), {"model": "another"}
    store = RunStore(tmp_path / "other", settings)
    with pytest.raises(InputError, match="other settings"):
        score_episodes(dataset, lambda share: other, store, score=target_for(dataset, store.root, settings))
    assert other.calls == []
    store = RunStore(tmp_path / "again", settings)
    score_episodes(dataset, lambda share: other, store, score=target_for(dataset, store.root, settings, name="gvl-another"))
    assert (path.parent / "gvl-another.parquet").is_file()
