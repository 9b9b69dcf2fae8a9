"""The GVL prompt: one trajectory's frames, shuffled, behind an anchor frame at 0%.

Shuffling is the paper's key idea: in time order a VLM just outputs rising numbers, so
the frames are shown in a seeded random order and the answer is mapped back through that
order. The default template is the paper's own prompt, word for word (typos included),
so results are comparable with the paper. Each image directly follows a text part that
ends with its label ("Frame 3: "), which is how answers are aligned to frames.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence, Union

import numpy as np

from gvl.errors import InputError
from gvl.types import ImagePart, Part, Prompt, TextPart

Template = Literal["paper", "json"]

# The paper's prompt (Appendix "Prompt", ../shared/paper/prompt.txt), split where images go.
PAPER_INTRO = (
    "You are an expert roboticist tasked to predict task completion percentages for frames of a "
    "robot for the task of {task_description}. The task completion percentages are between 0 and "
    "100, where 100 corresponds to full task completion. We provide several examples of the robot "
    "performing the task at various stages and their corresponding task completion percentages. "
    "Note that these frames are in random order, so please pay attention to the individual frames "
    "when reasoning about task completion percentage. "
)
PAPER_ANCHOR = "\n\nInitial robot scene: "
PAPER_ANCHOR_VALUE = "\n\nIn the initial robot scene, the task completion percentage is 0. "
PAPER_INSTRUCTION = (
    "\n\n Now, for the task of {task_description}, output the task completion percentage for the "
    "following frames that are presented in random order. For each frame, format your response as "
    "follow: Frame {i}: Frame Description: {}, Task Completion Percentages:{}%"
)
JSON_INSTRUCTION = (
    "\n\n Now, for the task of {task_description}, output the task completion percentage for the "
    "following frames that are presented in random order. Answer with a JSON list only, one object "
    'per frame: [{"frame": i, "description": "...", "progress": p}], where i is the frame number '
    "and p is its task completion percentage between 0 and 100."
)
INSTRUCTIONS: dict[str, str] = {"paper": PAPER_INSTRUCTION, "json": JSON_INSTRUCTION}

GOAL_INTRO = "\n\nGoal image, showing the scene when the task is complete: "
# With no task text the goal image names the task; the paper's "the task of {...}" becomes:
GOAL_AS_TASK = "the task shown in the goal image"


# One time step as shown: an image, or several camera views shown one after another
# under the same frame label (multi-camera episodes, `--camera-layout sequence`).
Frame = Union[bytes, tuple[bytes, ...]]


@dataclass(frozen=True)
class ShownFrames:
    """One trajectory's frames as they appear in a prompt.

    `images` are in time order; `order[j]` is the time position of the image shown as
    "Frame j+1". `progress` (percent, per time position) is known only for in-context
    examples; `task` lets an example come from another task or embodiment.
    """

    images: tuple[Frame, ...]
    order: tuple[int, ...]
    progress: tuple[float, ...] | None = None
    task: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "images", tuple(self.images))
        object.__setattr__(self, "order", tuple(int(i) for i in self.order))
        if not self.images:
            raise InputError("a trajectory shown in a prompt needs at least one frame")
        if sorted(self.order) != list(range(len(self.images))):
            raise InputError(
                f"order must be a permutation of 0..{len(self.images) - 1}, got {list(self.order)}"
            )
        if self.progress is not None:
            progress = tuple(float(p) for p in self.progress)
            if len(progress) != len(self.images):
                raise InputError(f"{len(progress)} progress values for {len(self.images)} frames")
            if not all(math.isfinite(p) and 0.0 <= p <= 100.0 for p in progress):
                raise InputError(f"progress values must be percentages in 0..100, got {list(progress)}")
            object.__setattr__(self, "progress", progress)


def permutation(n: int, seed: int | None, shuffle: bool = True) -> tuple[int, ...]:
    """The order frames are shown in: `order[j]` is the time position shown as "Frame j+1".

    Seeded, so a run can be repeated (and cached) exactly; `shuffle=False` keeps time
    order, the paper's no-shuffle ablation.
    """
    if n < 0:
        raise InputError(f"cannot order {n} frames")
    if not shuffle:
        return tuple(range(n))
    return tuple(int(i) for i in np.random.default_rng(seed).permutation(n))


def labels(query: ShownFrames) -> list[int]:
    """The frame labels the model is asked to answer for: 1..N, in the order shown."""
    return list(range(1, len(query.images) + 1))


def default_progress(n: int) -> tuple[float, ...]:
    """Known progress of an expert demonstration of `n` frames: t/T in percent, 0 to 100.

    An expert moves steadily towards the goal, so progress grows linearly with time. A
    single frame is taken to be the end of the episode (100), as `sample_indices` does.
    """
    if n < 1:
        raise InputError(f"an example needs at least one frame, got {n}")
    if n == 1:
        return (100.0,)
    return tuple(100.0 * t / (n - 1) for t in range(n))


class _Parts:
    """Collects text and images; consecutive text merges, so each image follows one text part."""

    def __init__(self) -> None:
        self.parts: list[Part] = []
        self.text = ""

    def add_text(self, text: str) -> None:
        self.text += text

    def add_image(self, data: Frame) -> None:
        if self.text:
            self.parts.append(TextPart(self.text))
            self.text = ""
        self.parts.extend(ImagePart(view) for view in ((data,) if isinstance(data, bytes) else data))

    def done(self) -> tuple[Part, ...]:
        if self.text:
            self.parts.append(TextPart(self.text))
            self.text = ""
        return tuple(self.parts)


def _fill(template: str, task: str | None) -> str:
    if task is None:
        return template.replace("the task of {task_description}", GOAL_AS_TASK)
    return template.replace("{task_description}", task)


def _clean_task(task: str | None) -> str | None:
    """The task as it reads inside "for the task of ...": no surrounding space or final period."""
    if task is None:
        return None
    cleaned = task.strip().rstrip(".").strip()
    return cleaned or None


def _percent(value: float) -> str:
    # The paper asks for integer percentages; examples show them the same way.
    return f"{value:.0f}%"


def _add_example(parts: _Parts, number: int, example: ShownFrames, query_task: str | None) -> None:
    """One in-context example: its frames shuffled, each followed by its known percentage."""
    progress = example.progress if example.progress is not None else default_progress(len(example.images))
    task = _clean_task(example.task) or query_task
    heading = f"Example {number}, for the task of {task}" if task else f"Example {number}, for {GOAL_AS_TASK}"
    parts.add_text(f"\n\n{heading}, frames in random order with their task completion percentages:")
    for label, position in enumerate(example.order, 1):
        parts.add_text(f"\nFrame {label}: ")
        parts.add_image(example.images[position])
        parts.add_text(f" Task Completion Percentages: {_percent(progress[position])}")


def build_prompt(
    task: str | None,
    anchor: Frame,
    query: ShownFrames,
    examples: Sequence[ShownFrames] = (),
    goal: bytes | None = None,
    template: Template = "paper",
) -> Prompt:
    """The request for one trajectory, as the paper lays it out.

    Task text, then the anchor (the query's own first frame, at 0%), then the in-context
    examples (the paper's "permute((o_1, v_1), ..., (o_M, v_M))", each example's frames
    shuffled and paired with their percentages), then the instruction and the query's
    frames as "Frame 1..N" in `query.order`. A goal image, when given, is shown after the
    task text; with no task text it stands for the task. An example without `progress`
    is taken to be an expert demonstration (`default_progress`).
    """
    task = _clean_task(task)
    if task is None and goal is None:
        raise InputError("a prompt needs a task text or a goal image")
    if template not in INSTRUCTIONS:
        raise InputError(f"unknown prompt template {template!r}; known: {', '.join(INSTRUCTIONS)}")
    parts = _Parts()
    parts.add_text(_fill(PAPER_INTRO, task))
    if goal is not None:
        parts.add_text(GOAL_INTRO)
        parts.add_image(goal)
    parts.add_text(PAPER_ANCHOR)
    parts.add_image(anchor)
    parts.add_text(PAPER_ANCHOR_VALUE)
    for number, example in enumerate(examples, 1):
        _add_example(parts, number, example, task)
    parts.add_text(_fill(INSTRUCTIONS[template], task))
    parts.add_text("\n")
    for label, position in enumerate(query.order, 1):
        parts.add_text(f"\nFrame {label}: ")
        parts.add_image(query.images[position])
    return Prompt(parts.done())


def render(prompt: Prompt, image: str = "[IMG]") -> str:
    """The prompt as one string with `image` where each image goes, as the paper prints it."""
    return "".join(p.text if isinstance(p, TextPart) else image for p in prompt.parts)
