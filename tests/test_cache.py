"""The response cache: exact-request keys, faithful round trips, many threads and processes."""
from __future__ import annotations

import pickle
import sqlite3
import threading

from hypothesis import given, settings, strategies as st

from gvl.backends.openai import OpenAIBackend
from gvl.cache import ResponseCache, completion_from_json, completion_to_json, request_key
from gvl.types import Completion, ImagePart, Prompt, TextPart, TokenLogprob, Usage

PROMPT = Prompt((TextPart("Frame 1:"), ImagePart(b"\xff\xd8one"), TextPart("Frame 2:"), ImagePart(b"\xff\xd8two")),
                system="expert")
ANSWER = Completion(
    text="Frame 1: Frame Description: gripper open, Task Completion Percentages: 10%",
    usage=Usage(1200, 30), model="m", finish_reason="stop",
    logprobs=(TokenLogprob("1", -0.2, (("1", -0.2), ("2", -1.9))), TokenLogprob("0", -0.05)),
)


def key_of(prompt: Prompt = PROMPT, **backend_options) -> str:
    backend_options.setdefault("base_url", "http://127.0.0.1:8000/v1")
    backend = OpenAIBackend(backend_options.pop("model", "m"), **backend_options)
    return request_key(backend.cache_key(), prompt)


# ----------------------------------------------------------------------------- keys


def test_equal_requests_have_equal_keys():
    assert key_of() == key_of(Prompt(tuple(PROMPT.parts), system="expert"))


def test_key_changes_with_anything_that_changes_the_answer():
    base = key_of()
    parts = list(PROMPT.parts)
    variants = {
        "model": key_of(model="other"),
        "temperature": key_of(temperature=0.7),
        "max_tokens": key_of(max_tokens=100),
        "logprobs": key_of(logprobs=True),
        "server": key_of(base_url="http://127.0.0.1:9000/v1"),
        "extra_body": key_of(extra_body={"top_k": 5}),
        "image bytes": key_of(Prompt((*parts[:3], ImagePart(b"\xff\xd8tw0")), system="expert")),
        "image type": key_of(Prompt((*parts[:3], ImagePart(b"\xff\xd8two", "image/png")), system="expert")),
        "frame order": key_of(Prompt((parts[0], parts[3], parts[2], parts[1]), system="expert")),
        "text": key_of(Prompt((TextPart("Frame 9:"), *parts[1:]), system="expert")),
        "system": key_of(Prompt(tuple(parts), system="novice")),
        "no system": key_of(Prompt(tuple(parts))),
        # the same characters, split differently, are a different request
        "part boundaries": key_of(Prompt((TextPart("Frame"), TextPart(" 1:"), *parts[1:]), system="expert")),
    }
    assert base not in variants.values()
    assert len(set(variants.values())) == len(variants)


def test_key_does_not_change_with_the_api_key_or_timeout():
    assert key_of(api_key="sk-first-1111111111") == key_of(api_key="sk-second-222222222") == key_of(timeout=5)


# ----------------------------------------------------------------------------- storage


def test_put_then_get_returns_the_same_completion(tmp_path):
    with ResponseCache(tmp_path / "c.sqlite") as cache:
        assert cache.get("k") is None
        cache.put("k", ANSWER)
        assert cache.get("k") == ANSWER
        assert len(cache) == 1


def test_entries_survive_reopening_and_pickling(tmp_path):
    path = tmp_path / "sub" / "c.sqlite"
    ResponseCache(path).put("k", ANSWER)
    reopened = pickle.loads(pickle.dumps(ResponseCache(path)))
    assert reopened.get("k") == ANSWER


def test_put_replaces_an_entry(tmp_path):
    cache = ResponseCache(tmp_path / "c.sqlite")
    cache.put("k", ANSWER)
    cache.put("k", Completion("newer"))
    assert cache.get("k") == Completion("newer") and len(cache) == 1


def test_one_file_in_wal_mode(tmp_path):
    path = tmp_path / "c.sqlite"
    ResponseCache(path).put("k", ANSWER)
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_default_location_follows_gvl_cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("GVL_CACHE_DIR", str(tmp_path / "here"))
    assert ResponseCache.default().path == tmp_path / "here" / "responses.sqlite"
    monkeypatch.delenv("GVL_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert ResponseCache.default().path == tmp_path / "xdg" / "gvl" / "responses.sqlite"


finite = st.floats(allow_nan=False, allow_infinity=False, width=32)
completions = st.builds(
    Completion,
    text=st.text(),
    usage=st.builds(Usage, st.integers(0, 10**7), st.integers(0, 10**7)),
    model=st.none() | st.text(max_size=20),
    finish_reason=st.none() | st.sampled_from(["stop", "length", "content_filter"]),
    logprobs=st.none() | st.lists(
        st.builds(TokenLogprob, st.text(max_size=5), finite,
                  st.lists(st.tuples(st.text(max_size=5), finite), max_size=3).map(tuple)),
        max_size=5,
    ).map(tuple),
)


@settings(max_examples=40, deadline=None)
@given(completions)
def test_any_completion_round_trips_through_its_stored_form(completion):
    assert completion_from_json(completion_to_json(completion)) == completion


# ----------------------------------------------------------------------------- concurrency


def test_many_threads_and_two_connections_share_one_file(tmp_path):
    """32 threads over two cache objects (as two processes would hold) write and read at once."""
    path = tmp_path / "c.sqlite"
    caches = [ResponseCache(path), ResponseCache(path)]
    errors: list[BaseException] = []
    start = threading.Barrier(32)

    def work(worker: int) -> None:
        cache = caches[worker % 2]
        try:
            start.wait()
            for i in range(25):
                key = f"{worker}-{i}"
                cache.put(key, Completion(key, Usage(worker, i)))
                assert cache.get(key) == Completion(key, Usage(worker, i))
                cache.get(f"{(worker + 1) % 32}-{i}")  # someone else's, maybe not there yet
        except BaseException as exc:  # reported below: a thread's failure must fail the test
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(w,)) for w in range(32)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert errors == []
    fresh = ResponseCache(path)
    assert len(fresh) == 32 * 25
    assert fresh.get("31-24") == Completion("31-24", Usage(31, 24))
