"""From a model's free-text answer to per-frame progress, aligned by frame label.

Real answers drift from the requested format (markdown, JSON, chatter around the list,
frames out of order, dropped or repeated lines, truncation), and a value attributed to the
wrong frame silently corrupts every metric downstream. So records are matched by the
label the model wrote ("Frame 7"), never by their position in the answer; anything
doubtful becomes a missing value (NaN) with a reason, never a guess, a 0 or a rescaled
number.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Any, Literal, Sequence

AnswerStatus = Literal["ok", "partial", "refused", "unparseable"]


@dataclass(frozen=True)
class FrameAnswer:
    """The model's answer for one frame label: progress in percent (0-100, after clipping)."""

    label: int
    progress: float
    description: str | None = None


@dataclass(frozen=True)
class ParsedAnswer:
    """Every usable record of an answer, plus what went wrong with the rest.

    `answers` holds at most one record per expected label, sorted by label. `missing`:
    expected labels without a value. `duplicated`: labels answered more than once (kept
    only when every copy gives the same value, otherwise dropped: there is no telling
    which copy belongs to the frame). `clipped`: labels whose value was outside 0-100.
    `unexpected`: labels that were not asked for (ignored). `truncated`: the answer ended
    inside its last record, whose value was dropped (a cut "40%" reads as "4").
    """

    status: AnswerStatus
    answers: tuple[FrameAnswer, ...] = ()
    missing: tuple[int, ...] = ()
    duplicated: tuple[int, ...] = ()
    clipped: tuple[int, ...] = ()
    unexpected: tuple[int, ...] = ()
    truncated: bool = False


@dataclass(frozen=True)
class _Record:
    label: int
    value: float
    description: str | None


# ----------------------------------------------------------------------------- text format

_NUMBER = r"(-?\d+(?:\.\d+)?)"
# A frame label at the start of a line (or right after a previous record's "%"), with the
# decorations models add: bullets, headings, list numbers, bold or italic markers.
_LABEL = re.compile(
    r"(?:^|(?<=%))[ \t>#*_|,;\-+\u2022]*(?:\d+[.)][ \t*_]+)?frame\s*#?\s*(\d{1,9})\s*[*_]*\s*[:.)|=\-\u2013\u2014]",
    re.IGNORECASE | re.MULTILINE,
)
_VALUE_TAIL = r"[\s*_]*(?:(?:is|of|[:=\-\u2013\u2014])[\s*_:]*)?" + _NUMBER + r"[ \t]*(%|percent\b)?"
_PERCENT_KEY = re.compile(
    r"(?:task\s*)?(?:(?:completion|progress)\s*)?percent(?:age)?s?\b" + _VALUE_TAIL, re.IGNORECASE
)
_PROGRESS_KEY = re.compile(r"(?:task\s*)?(?:completion|progress)\b" + _VALUE_TAIL, re.IGNORECASE)
_BARE_PERCENT = re.compile(_NUMBER + r"[ \t]*(%|percent\b)", re.IGNORECASE)
# "Frame 3: 40" -- a number right after the label, alone or before a separator.
_LEADING_VALUE = re.compile(r"\A[\s*_:]*" + _NUMBER + r"[ \t]*(%)?[ \t*_]*(?=\n|\Z|[,;|(\u2013\u2014]| - )")
_CUES = (_PERCENT_KEY, _PROGRESS_KEY, _BARE_PERCENT, _LEADING_VALUE)
_CUE_PERCENT, _CUE_PROGRESS = 0, 1
_DESCRIPTION = re.compile(r"(?:frame\s*)?description\s*[*_]*\s*[:=\-\u2013\u2014]\s*[*_]*", re.IGNORECASE)
REFUSAL = re.compile(
    r"\b(?:sorry|apologi[sz]e|can[\u2019']?t|cannot|can not|unable|not able to|as an ai|"
    r"won[\u2019']?t be able|will not|i must decline|not possible)\b",
    re.IGNORECASE,
)


def _clean(text: str) -> str | None:
    cleaned = " ".join(text.split()).strip(" ,;:-\u2013\u2014*_|`")
    return cleaned or None


def _find_value(segment: str) -> tuple[re.Match[str], int, bool] | None:
    """The value of one record, which cue found it, and whether it carried a percent sign.

    Most specific cue first, first match of that cue: descriptions come before values in
    the requested format and may hold other numbers ("2 of 3 cups", "50% open"), while
    text after the last record (an epilogue) must not lend it a value.
    """
    for cue, pattern in enumerate(_CUES):
        match = pattern.search(segment)
        if match:
            return match, cue, bool(match.group(2))
    return None


def _description(segment: str, value: re.Match[str]) -> str | None:
    field = _DESCRIPTION.search(segment, 0, value.start())
    if field:
        return _clean(segment[field.end(): value.start()])
    before = _clean(segment[: value.start()])
    if before:
        return before
    after = segment[value.end():].split("\n", 1)[0]
    return _clean(after)


@dataclass(frozen=True)
class _Found:
    record: _Record
    cue: int  # which pattern of `_find_value` read the value
    has_percent: bool


def _text_records(text: str, expected: int) -> tuple[list[_Record], bool]:
    """Records of the paper's line format and its variants; and whether the last was cut off."""
    labels = list(_LABEL.finditer(text))
    found: list[_Found] = []
    last_segment_has_value = False
    for k, label in enumerate(labels):
        end = labels[k + 1].start() if k + 1 < len(labels) else len(text)
        segment = text[label.end(): end]
        hit = _find_value(segment)
        if hit is None:
            continue
        value, cue, has_percent = hit
        number = float(value.group(1))
        if not math.isfinite(number):
            continue
        record = _Record(int(label.group(1)), number, _description(segment, value))
        found.append(_Found(record, cue, has_percent))
        last_segment_has_value = k + 1 == len(labels)
    truncated = last_segment_has_value and _looks_cut(found, expected)
    if truncated:
        found.pop()
    return [f.record for f in found], truncated


def _looks_cut(found: list[_Found], expected: int) -> bool:
    """Whether the last record's value may come from an answer cut off inside that record.

    Cuts land mid-number ("40%" -> "4") or inside a description holding a number
    ("gripper 50% open, Task Compl"). A last value written unlike all the others is
    suspect; so is a lone value, in an answer that should hold several, unless it is named
    as a percentage and carries its "%". (A cut that leaves a last record looking like
    all the others, e.g. "desc, 40%" answers cut after "gripper 50%", cannot be told.)
    """
    last = found[-1]
    shapes = {(f.cue, f.has_percent) for f in found[:-1]}
    if shapes:
        return len(shapes) == 1 and shapes != {(last.cue, last.has_percent)}
    return expected > 1 and not (last.has_percent and last.cue in (_CUE_PERCENT, _CUE_PROGRESS))


# ----------------------------------------------------------------------------- JSON format

_LABEL_KEYS = {"frame", "frameid", "framenumber", "frameindex", "framelabel", "frameno", "label", "id", "index", "idx"}
_LABEL_STRING = re.compile(r"^\s*(?:frame\s*#?\s*)?(\d{1,9})\s*$", re.IGNORECASE)


def _key(name: Any) -> str:
    return re.sub(r"[^a-z0-9]", "", str(name).lower())


def _is_value_key(name: str) -> bool:
    return any(word in name for word in ("progress", "percent", "completion")) or name in {"value", "score"}


def _as_number(value: Any) -> float | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        try:
            number = float(value)
        except OverflowError:
            return None
    elif isinstance(value, str):
        match = re.fullmatch(r"\s*" + _NUMBER + r"\s*%?\s*", value)
        if not match:
            return None
        number = float(match.group(1))
    else:
        return None
    return number if math.isfinite(number) else None


def _as_label(value: Any) -> int | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, str):
        match = _LABEL_STRING.match(value)
        return int(match.group(1)) if match else None
    return None


def _record_from_object(obj: dict, label: int | None = None) -> _Record | None:
    """A record from {"frame": 3, "description": ..., "progress": 40} (label may come from outside)."""
    value = description = None
    for name, item in obj.items():
        key = _key(name)
        if label is None and key in _LABEL_KEYS:
            label = _as_label(item)
        elif value is None and _is_value_key(key):
            value = _as_number(item)
        elif description is None and "desc" in key and isinstance(item, str):
            description = _clean(item)
    if label is None or value is None:
        return None
    return _Record(label, value, description)


def _json_records(data: Any) -> list[_Record]:
    """Records from a decoded JSON value: a list of frame objects, an object holding such a
    list ({"frames": [...]}), one frame object, or a map from labels to values or objects
    ({"1": 40, "Frame 2": {"progress": 55}}). A bare list of numbers has no labels and
    gives nothing: aligning it by position is exactly the error this module avoids."""
    if isinstance(data, list):
        return [r for item in data if isinstance(item, dict) for r in [_record_from_object(item)] if r]
    if not isinstance(data, dict):
        return []
    single = _record_from_object(data)
    if single:
        return [single]
    by_label = []
    for name, item in data.items():
        label = _as_label(name) if isinstance(name, str) else None
        if label is None:
            continue
        if isinstance(item, dict):
            record = _record_from_object(item, label)
        else:
            number = _as_number(item)
            record = _Record(label, number, None) if number is not None else None
        if record:
            by_label.append(record)
    if by_label:
        return by_label
    for item in data.values():
        if isinstance(item, (list, dict)):
            nested = _json_records(item)
            if nested:
                return nested
    return []


def _all_json_records(text: str) -> list[_Record]:
    """Records from every JSON value embedded in the text (fenced or bare).

    Scanning every bracket also recovers the complete objects of a truncated list.
    """
    decoder = json.JSONDecoder()
    records: list[_Record] = []
    position = 0
    while True:
        starts = [i for i in (text.find("[", position), text.find("{", position)) if i >= 0]
        if not starts:
            return records
        start = min(starts)
        try:
            data, end = decoder.raw_decode(text, start)
        except (ValueError, RecursionError):
            position = start + 1
            continue
        try:
            found = _json_records(data)
        except RecursionError:
            found = []
        records.extend(found)
        position = end if found else start + 1


# ----------------------------------------------------------------------------- both


def parse_answer(text: str, labels: Sequence[int]) -> ParsedAnswer:
    """Classify an answer and collect its per-frame values for the expected `labels`.

    JSON in the answer wins when it holds frame records; otherwise the paper's line format
    is read. Status: `ok` when every expected label has exactly one value; `partial`
    when some do; `refused` when none do and the model declined; `unparseable` otherwise.
    Never raises on any string.
    """
    if not isinstance(text, str):
        text = "" if text is None else str(text)
    expected = list(dict.fromkeys(int(label) for label in labels))
    wanted = set(expected)
    records = _all_json_records(text)
    truncated = False
    if not records:
        records, truncated = _text_records(text, len(expected))

    unexpected = sorted({r.label for r in records if r.label not in wanted})
    by_label: dict[int, list[_Record]] = {}
    for record in records:
        if record.label in wanted:
            by_label.setdefault(record.label, []).append(record)

    answers, clipped, duplicated = [], [], []
    for label in sorted(by_label):
        copies = by_label[label]
        if len(copies) > 1:
            duplicated.append(label)
            if len({c.value for c in copies}) > 1:
                continue
        value = copies[0].value
        if not 0.0 <= value <= 100.0:
            clipped.append(label)
            value = min(100.0, max(0.0, value))
        description = next((c.description for c in copies if c.description), None)
        answers.append(FrameAnswer(label, value, description))
    missing = [label for label in expected if label not in by_label]

    if not answers:
        status: AnswerStatus = "refused" if REFUSAL.search(text) else "unparseable"
    elif missing or duplicated:
        status = "partial"
    else:
        status = "ok"
    return ParsedAnswer(
        status=status,
        answers=tuple(answers),
        missing=tuple(sorted(missing)),
        duplicated=tuple(duplicated),
        clipped=tuple(clipped),
        unexpected=tuple(unexpected),
        truncated=truncated,
    )


def to_time_order(parsed: ParsedAnswer, order: Sequence[int]) -> tuple[list[float], list[str | None]]:
    """Values (0-1) and descriptions in time order, undoing the shuffle.

    `order[j]` is the time position of the frame shown as "Frame j+1" (see
    `gvl.method.prompt.permutation`). Frames without an answer get NaN and None.
    """
    values = [math.nan] * len(order)
    descriptions: list[str | None] = [None] * len(order)
    for answer in parsed.answers:
        if 1 <= answer.label <= len(order):
            position = order[answer.label - 1]
            values[position] = answer.progress / 100.0
            descriptions[position] = answer.description
    return values, descriptions
