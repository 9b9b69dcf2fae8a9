"""The answer parser: every real-world variant, aligned by label, never raising."""
from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings, strategies as st
from scipy.stats import spearmanr

from tests.conftest import shared_path
from gvl.method.parse import FrameAnswer, parse_answer, to_time_order
from gvl.method.voc import voc


def values_of(parsed) -> dict[int, float]:
    return {a.label: a.progress for a in parsed.answers}


def replay_line(label: int, description: str, percent: float) -> str:
    """One line exactly as ../shared/tools/replay_vlm.py answers (Gemini's recorded format)."""
    return f"Frame {label}: Frame Description: {description}, Task Completion Percentages: {percent:.0f}%"


# --------------------------------------------------------------------------- never raises

FRAGMENTS = st.sampled_from([
    "Frame", "frame ", " ", "\n", ":", "**", "*", "%", "-", "1", "2", "30", "-7", "4.5", "100", "1e999",
    "Description", "Task Completion Percentages", "Percentage", "progress", "{", "}", "[", "]", '"',
    '"frame"', '"progress"', ",", "```json", "```", "NaN", "Infinity", "9" * 30, "sorry", "\u2014", "#",
])


@given(st.text())
@settings(max_examples=300)
def test_never_raises_on_arbitrary_text(text):
    parsed = parse_answer(text, range(1, 11))
    assert parsed.status in {"ok", "partial", "refused", "unparseable"}
    assert all(0.0 <= a.progress <= 100.0 and 1 <= a.label <= 10 for a in parsed.answers)


@given(st.lists(FRAGMENTS, max_size=60).map("".join))
@settings(max_examples=300)
def test_never_raises_on_answer_like_noise(text):
    parsed = parse_answer(text, range(1, 6))
    labels = [a.label for a in parsed.answers]
    assert labels == sorted(set(labels))
    assert set(labels).isdisjoint(parsed.missing)
    assert all(math.isfinite(a.progress) and 0.0 <= a.progress <= 100.0 for a in parsed.answers)


# --------------------------------------------------------------------------- round trips

# Descriptions with commas, colons and numbers; no "p", so no word can read as a value key.
WORDS = st.text("abcdefghijklmnoqrstuvwxyz0123456789()'", min_size=1, max_size=8)
DESCRIPTIONS = st.lists(st.tuples(st.sampled_from([" ", ", ", ": ", " - "]), WORDS), max_size=6).map(
    lambda items: "The" + "".join(sep + word for sep, word in items) + " end"
)
STYLES = ["replay", "bold", "singular", "no_percent", "json", "json_fenced", "json_object"]


def render_answer(style: str, records: list[tuple[int, float, str]]) -> str:
    if style.startswith("json"):
        data = [{"frame": label, "description": d, "progress": v} for label, v, d in records]
        if style == "json_fenced":
            return "Here is my answer:\n```json\n" + json.dumps(data, indent=2) + "\n```\nDone."
        if style == "json_object":
            return json.dumps({"frames": data})
        return json.dumps(data)
    lines = []
    for label, value, description in records:
        number = f"{value:g}"
        if style == "replay":
            lines.append(f"Frame {label}: Frame Description: {description}, Task Completion Percentages: {number}%")
        elif style == "bold":
            lines.append(f"**Frame {label}:** Frame Description: {description}, Task Completion Percentages: {number}%")
        elif style == "singular":
            lines.append(f"Frame {label}: Frame Description: {description}, Task Completion Percentage: {number}%")
        else:
            lines.append(f"Frame {label}: Frame Description: {description}, Task Completion Percentages: {number}")
    return "Sure, here are my estimates.\n\n" + "\n".join(lines) + "\n\nLet me know if you need more."


@st.composite
def answers(draw):
    labels = draw(st.lists(st.integers(1, 300), min_size=1, max_size=30, unique=True))
    values = draw(st.lists(st.integers(0, 1000).map(lambda x: x / 10), min_size=len(labels), max_size=len(labels)))
    descriptions = draw(st.lists(DESCRIPTIONS, min_size=len(labels), max_size=len(labels)))
    shown = draw(st.permutations(list(zip(labels, values, descriptions))))
    return draw(st.sampled_from(STYLES)), labels, shown


@given(answers())
@settings(max_examples=200)
def test_well_formed_answers_parse_back_exactly(case):
    style, labels, records = case
    parsed = parse_answer(render_answer(style, records), labels)
    assert parsed.status == "ok", parsed
    assert parsed.answers == tuple(FrameAnswer(label, v, d) for label, v, d in sorted(records))
    assert parsed.missing == parsed.duplicated == parsed.clipped == parsed.unexpected == ()


@given(answers(), st.data())
@settings(max_examples=100)
def test_dropped_records_stay_missing_and_the_rest_keep_their_labels(case, data):
    style, labels, records = case
    keep = data.draw(st.lists(st.booleans(), min_size=len(records), max_size=len(records)))
    kept = [r for r, k in zip(records, keep) if k]
    parsed = parse_answer(render_answer(style, kept), labels)
    if parsed.truncated:
        # A lone value without "%" where several were asked for may be a cut-off answer:
        # it is dropped rather than trusted.
        assert len(kept) == 1 and style == "no_percent" and len(records) > 1
        kept = []
    assert values_of(parsed) == {label: v for label, v, _ in kept}
    assert set(parsed.missing) == {label for label, _, _ in records} - {label for label, _, _ in kept}
    assert parsed.status == ("unparseable" if not kept else "ok" if len(kept) == len(records) else "partial")


# --------------------------------------------------------------------------- real-world variants


def test_replay_server_format_with_commas_colons_and_numbers_in_descriptions():
    text = "\n".join([
        replay_line(2, "At 0:45, the arm (2 of 3 joints) is 50% extended", 40),
        replay_line(1, "The robot arm is in its initial position", 0),
        replay_line(3, "Frame 2 repeated: cup lifted 10 cm, gripper closed", 95),
    ])
    parsed = parse_answer(text, [1, 2, 3])
    assert parsed.status == "ok"
    assert values_of(parsed) == {1: 0.0, 2: 40.0, 3: 95.0}
    assert parsed.answers[1].description == "At 0:45, the arm (2 of 3 joints) is 50% extended"
    assert parsed.answers[2].description == "Frame 2 repeated: cup lifted 10 cm, gripper closed"


@pytest.mark.parametrize("text", [
    "**Frame 1:** Frame Description: start, Task Completion Percentages: 10%\n**Frame 2:** Frame Description: end, Task Completion Percentages: 90%",
    "**Frame 1**: Frame Description: start, Task Completion Percentages: 10%\n**Frame 2**: Frame Description: end, Task Completion Percentages: 90%",
    "### Frame 1:\n- **Frame Description:** start\n- **Task Completion Percentage:** 10%\n\n### Frame 2:\n- **Frame Description:** end\n- **Task Completion Percentage:** 90%",
    "1. **Frame 1:** start, 10%\n2. **Frame 2:** end, 90%",
    "Frame 1: Frame Description: start, Task Completion Percentage: 10%\nFrame 2: Frame Description: end, Task Completion Percentage: 90%",
    "Frame 1: Frame Description: start, Task Completion Percentages: 10\nFrame 2: Frame Description: end, Task Completion Percentages: 90",
    "Frame 1: 10\nFrame 2: 90",
    "Frame 1 - start - Progress: 10\nFrame 2 - end - Progress: 90",
    "Frame 1: start (10 percent)\nFrame 2: end (90 percent)",
    "Frame 2: Frame Description: end, Task Completion Percentages: 90%\nFrame 1: Frame Description: start, Task Completion Percentages: 10%",
    "Frame 1: Frame Description: start, Task Completion Percentages: 10% Frame 2: Frame Description: end, Task Completion Percentages: 90%",
], ids=["bold", "bold-label-only", "markdown-fields", "numbered-list", "singular", "no-percent",
        "bare-numbers", "progress-key", "percent-word", "out-of-order", "one-line"])
def test_text_variants(text):
    parsed = parse_answer(text, [1, 2])
    assert parsed.status == "ok", parsed
    assert values_of(parsed) == {1: 10.0, 2: 90.0}


def test_descriptions_are_read_from_the_description_field():
    text = "### Frame 1:\n- **Frame Description:** the gripper, at 3 cm: open\n- **Task Completion Percentage:** 10%"
    assert parse_answer(text, [1]).answers[0].description == "the gripper, at 3 cm: open"


def test_decimals_are_kept():
    parsed = parse_answer("Frame 1: Frame Description: a, Task Completion Percentages: 12.5%", [1])
    assert parsed.answers == (FrameAnswer(1, 12.5, "a"),)


def test_preamble_and_epilogue_lend_no_values():
    text = (
        "Let me analyse the 3 frames. Frame ordering is random; 100% means done.\n\n"
        "Frame 1: Frame Description: a, Task Completion Percentages: 20%\n"
        "Frame 2: Frame Description: b, Task Completion Percentages: 60%\n\n"
        "Overall, the task is about 60% complete and took 2 attempts."
    )
    parsed = parse_answer(text, [1, 2])
    assert parsed.status == "ok" and values_of(parsed) == {1: 20.0, 2: 60.0}


@pytest.mark.parametrize("text", [
    '```json\n[{"frame": 1, "description": "a, b: 3", "progress": 10}, {"frame": 2, "description": "c", "progress": 90}]\n```',
    'Sure:\n[{"frame": 2, "description": "c", "progress": 90.0}, {"frame": 1, "description": "a, b: 3", "progress": 10}]\nThanks!',
    '{"frames": [{"frame": 1, "progress": "10%"}, {"frame": 2, "progress": 90}]}',
    '{"predictions": {"Frame 1": 10, "Frame 2": {"task_completion_percentage": 90}}}',
    '{"1": 10, "2": 90}',
    '```\n[{"frame_id": "Frame 1", "frame_description": "a", "task_completion_percentage": 10},\n'
    ' {"frame_id": "Frame 2", "frame_description": "c", "task_completion_percentage": 90}]\n```',
], ids=["fenced", "bare-list", "frames-object", "nested-map", "label-map", "long-keys"])
def test_json_variants(text):
    parsed = parse_answer(text, [1, 2])
    assert parsed.status == "ok", parsed
    assert values_of(parsed) == {1: 10.0, 2: 90.0}


def test_truncated_json_keeps_complete_records():
    text = '[{"frame": 1, "progress": 10}, {"frame": 2, "progress": 90}, {"frame": 3, "prog'
    parsed = parse_answer(text, [1, 2, 3])
    assert parsed.status == "partial" and values_of(parsed) == {1: 10.0, 2: 90.0} and parsed.missing == (3,)


def test_a_list_of_numbers_is_never_aligned_by_position():
    assert parse_answer("[10, 50, 90]", [1, 2, 3]).status == "unparseable"


# --------------------------------------------------------------------------- statuses and flags


def test_missing_frames_stay_missing_and_values_are_not_rescaled():
    text = "\n".join(replay_line(label, "x", 90) for label in (1, 2, 4))
    parsed = parse_answer(text, [1, 2, 3, 4])
    assert parsed.status == "partial" and parsed.missing == (3,)
    values, descriptions = to_time_order(parsed, [0, 1, 2, 3])
    assert values[:2] == [0.9, 0.9] and math.isnan(values[2]) and values[3] == 0.9
    assert descriptions[2] is None


def test_conflicting_duplicates_are_dropped_and_equal_ones_kept():
    text = "\n".join([replay_line(1, "a", 10), replay_line(2, "b", 20), replay_line(1, "c", 70),
                      replay_line(3, "d", 30), replay_line(3, "d again", 30)])
    parsed = parse_answer(text, [1, 2, 3])
    assert parsed.status == "partial"
    assert parsed.duplicated == (1, 3) and parsed.missing == ()
    assert values_of(parsed) == {2: 20.0, 3: 30.0}
    assert math.isnan(to_time_order(parsed, [0, 1, 2])[0][0])


def test_out_of_range_values_are_clipped_and_flagged():
    text = "\n".join([replay_line(1, "a", -5), replay_line(2, "b", 150), replay_line(3, "c", 50)])
    parsed = parse_answer(text, [1, 2, 3])
    assert parsed.status == "ok" and parsed.clipped == (1, 2)
    assert values_of(parsed) == {1: 0.0, 2: 100.0, 3: 50.0}


def test_labels_not_asked_for_are_ignored():
    text = "\n".join(replay_line(label, "x", 10 * label) for label in (0, 1, 2, 7))
    parsed = parse_answer(text, [1, 2])
    assert parsed.status == "ok" and parsed.unexpected == (0, 7) and values_of(parsed) == {1: 10.0, 2: 20.0}


def test_refusals():
    for text in ["I'm sorry, but I can't help with estimating progress for these images.",
                 "As an AI, I am unable to assess these frames.", "I cannot determine this."]:
        assert parse_answer(text, [1, 2]).status == "refused"


def test_garbage_is_unparseable():
    garbage = "Frame: Frame Description: , Task Completion Percentages: %%\n" + "lorem ipsum " * 20
    for text in [garbage, "", "   ", "The frames show a robot."]:
        parsed = parse_answer(text, [1, 2])
        assert parsed.status == "unparseable" and parsed.answers == () and parsed.missing == (1, 2)


def test_an_answer_cut_inside_its_last_number_loses_that_value():
    full = "\n".join(replay_line(label, "arm moving", 40 + label) for label in (1, 2, 3))
    cut = full[: full.rindex("%") - 1]  # "...Percentages: 43%" -> "...Percentages: 4"
    parsed = parse_answer(cut, [1, 2, 3])
    assert parsed.truncated and parsed.status == "partial" and parsed.missing == (3,)
    assert values_of(parsed) == {1: 41.0, 2: 42.0}
    assert not parse_answer(full, [1, 2, 3]).truncated


CUT_WORDS = st.sampled_from(["arm", "50%", "2", "of", "3", "cups,", "at", "0:45", "12.5%", "open"])


@given(
    st.lists(st.tuples(st.lists(CUT_WORDS, min_size=1, max_size=5).map(" ".join), st.integers(0, 1000)),
             min_size=2, max_size=12),
    st.data(),
)
@settings(max_examples=200)
def test_a_cut_anywhere_never_gives_a_frame_a_wrong_value(records, data):
    """The replay server's `truncate` fault cuts answers at any character."""
    truth = {label: value / 10 for label, (_, value) in enumerate(records, 1)}
    full = "\n".join(
        f"Frame {label}: Frame Description: {d}, Task Completion Percentages: {v / 10:g}%"
        for label, (d, v) in enumerate(records, 1)
    )
    cut = full[: data.draw(st.integers(0, len(full)))]
    parsed = parse_answer(cut, list(truth))
    assert all(truth[a.label] == a.progress for a in parsed.answers), (cut, parsed)


def test_an_answer_cut_inside_a_description_loses_that_frame():
    full = "\n".join(replay_line(label, "arm moving", 40) for label in (1, 2, 3))
    parsed = parse_answer(full[: full.rindex("arm") + 2], [1, 2, 3])
    assert parsed.status == "partial" and parsed.missing == (3,)


def test_non_string_input_is_unparseable():
    assert parse_answer(None, [1]).status == "unparseable"  # type: ignore[arg-type]


# --------------------------------------------------------------------------- real recorded answers


def test_recorded_gemini_answers_parse_back_to_their_voc():
    """Gemini's real descriptions, in the replay format and the order Gemini saw them."""
    files = sorted(shared_path("data", "gvl_site").glob("*.json"))
    assert files
    for path in files:
        frames = json.loads(path.read_text())["frames"]
        shown = sorted(frames, key=lambda f: f["frame_order"])
        text = "\n".join(replay_line(j + 1, f.get("frame_description", ""), f["number"]) for j, f in enumerate(shown))
        order = [int(f["frame_id"]) for f in shown]
        parsed = parse_answer(text, range(1, len(shown) + 1))
        assert parsed.status == "ok", (path.name, parsed)
        values, _ = to_time_order(parsed, order)
        truth = [float(f["number"]) for f in sorted(frames, key=lambda f: int(f["frame_id"]))]
        assert values == pytest.approx([round(v) / 100 for v in truth]), path.name
        assert voc(values) == pytest.approx(spearmanr([round(v) for v in truth], range(len(truth))).statistic)
