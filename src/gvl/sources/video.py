"""Frames of a video file (or of a time window of one), decoding only what is asked.

A 30-frame prediction on a long video must not pay for decoding and converting every
frame. The reader first demuxes the stream's packets without decoding them (cheap: it
only reads the container) to learn every frame's timestamp and where the keyframes are.
For the frames asked it then plans, per wanted frame, whether to keep decoding forward
from where the decoder is or to seek to the keyframe before the frame, whichever decodes
fewer frames (`plan_decode`, a pure function). Dense keyframes (LeRobot encodes one every
2 frames) make it seek for every frame; sparse ones (the ALOHA clips: one every ~8 s)
make it one sequential pass. Either way only the wanted frames are converted to arrays,
which is the expensive step, so memory holds only those frames whatever the video length.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Iterator, Sequence

import av
from av.video.reformatter import VideoReformatter
import numpy as np

from gvl.errors import InputError
from gvl.sources.indices import checked_indices

VIDEO_EXTENSIONS = frozenset({".mp4", ".webm", ".mkv", ".mov", ".avi", ".m4v"})

# What one seek costs, in frames decoded: flushing the decoder, refilling its threads and
# decoding a keyframe (dearer than a predicted frame). Measured by
# benchmarks/frame_extraction.py on 848x360 H.264; only the order of magnitude matters.
DEFAULT_SEEK_COST = 8.0

# Frame threading decodes several frames at once but delays each output by a frame per
# thread, a latency every seek pays again: it pays off only on runs at least this long.
FRAME_THREADING_MIN_RUN = 30


# --------------------------------------------------------------------------- planning (pure)


@dataclass(frozen=True)
class Run:
    """Seek to the frame at position `start` (a keyframe), then decode forward to `targets`."""

    start: int
    targets: tuple[int, ...]


def plan_decode(wanted: Sequence[int], keyframes: Sequence[int], seek_cost: float) -> list[Run]:
    """Runs that decode the fewest frames to reach every `wanted` position.

    `wanted` and `keyframes` are sorted positions in presentation order; position 0 is
    always a valid starting point. For each wanted frame, continuing forward decodes the
    frames since the last one reached; seeking decodes from the keyframe before it plus
    `seek_cost`. The choice for one frame does not change the state for the next (the
    decoder ends at that frame either way), so choosing greedily is optimal. With
    `seek_cost=inf` the plan is one sequential pass; with 0 it seeks whenever that skips
    anything.
    """
    runs: list[Run] = []
    position: int | None = None
    for frame in wanted:
        keyframe = _keyframe_before(frame, keyframes)
        if position is not None and frame - position <= frame - keyframe + 1 + seek_cost:
            runs[-1] = Run(runs[-1].start, runs[-1].targets + (frame,))
        else:
            runs.append(Run(keyframe, (frame,)))
        position = frame
    return runs


def _mean_run_length(runs: Sequence[Run]) -> float:
    """Frames decoded per run, on average."""
    return sum(run.targets[-1] - run.start + 1 for run in runs) / len(runs)


def _keyframe_before(position: int, keyframes: Sequence[int]) -> int:
    at = bisect.bisect_right(keyframes, position)
    return keyframes[at - 1] if at else 0


# --------------------------------------------------------------------------- the stream index


@dataclass(frozen=True)
class StreamIndex:
    """Timestamps of the demuxed frames in presentation order and which are keyframes.

    It spans the window plus the frames from the keyframe before it, so a run can start
    there; `first` is the position of the window's frame 0 and `count` its length.
    """

    pts: np.ndarray  # int64, sorted
    keyframes: tuple[int, ...]  # positions into `pts`
    first: int
    count: int
    time_base: Fraction
    fps: float | None

    @property
    def timestamps(self) -> np.ndarray:
        """Seconds (pts x time base) of the window's frames."""
        return self.pts[self.first : self.first + self.count] * float(self.time_base)

    def position_of(self, pts: int | None) -> int | None:
        if pts is None:
            return None
        position = int(np.searchsorted(self.pts, pts))
        return position if position < len(self.pts) and self.pts[position] == pts else None


def index_stream(container, path: Path, start_s: float | None = None, end_s: float | None = None) -> StreamIndex:
    """Demux (never decode) the packets of the window [start_s, end_s) of the video open in `container`."""
    stream = container.streams.video[0]
    time_base = stream.time_base
    rate = stream.average_rate or stream.guessed_rate
    fps = float(rate) if rate else None
    end_pts = None if end_s is None else end_s / time_base
    seek_pts = 0 if start_s is None else max(0, int((start_s - _tolerance(fps)) / time_base))
    if seek_pts:
        container.seek(seek_pts, stream=stream, backward=True)
    pts, keys = _demux_timestamps(container, stream, end_pts)
    if seek_pts and (not pts or min(pts) > seek_pts):
        # The container's seek index overshot the window start: read from the top.
        container.seek(0, stream=stream, backward=True)
        pts, keys = _demux_timestamps(container, stream, end_pts)
    if not pts:
        raise InputError(f"{path}: the video has no frames")
    order = np.argsort(pts, kind="stable")
    pts_sorted = np.asarray(pts, dtype=np.int64)[order]
    keyframes = tuple(int(p) for p in np.flatnonzero(np.asarray(keys)[order]))
    first, stop = _window(pts_sorted * float(time_base), start_s, end_s, fps)
    if stop <= first:
        raise InputError(f"{path}: no frames between {start_s or 0}s and {end_s if end_s is not None else 'the end'}")
    return StreamIndex(pts_sorted, keyframes, first, stop - first, time_base, fps)


def _demux_timestamps(container, stream, end_pts: float | None) -> tuple[list[int], list[bool]]:
    """Packet timestamps and keyframe flags, stopping soon after `end_pts`.

    Packets come in decode order, so frames shown before a keyframe may follow it (open
    GOPs); reading stops only at the first packet shown after the first keyframe past the
    end, which no frame of the window can follow.
    """
    pts: list[int] = []
    keys: list[bool] = []
    stop_after: int | None = None
    try:
        for packet in container.demux(stream):
            if packet.size == 0 or packet.pts is None or packet.is_discard:
                continue
            if stop_after is not None and packet.pts > stop_after:
                break
            pts.append(packet.pts)
            keys.append(packet.is_keyframe)
            if end_pts is not None and stop_after is None and packet.is_keyframe and packet.pts >= end_pts:
                stop_after = packet.pts
    except av.error.FFmpegError as error:
        if not pts:
            raise InputError(f"{container.name}: cannot read the video ({error})") from None
    return pts, keys


def _window(times: np.ndarray, start_s: float | None, end_s: float | None, fps: float | None) -> tuple[int, int]:
    """Positions [first, stop) of the frames whose time is in [start_s, end_s).

    Half a frame of tolerance absorbs timestamp rounding: LeRobot's `to_timestamp` is
    `from_timestamp + length / fps`, and its last frame sits one frame before it.
    """
    tolerance = _tolerance(fps)
    first = 0 if start_s is None else int(np.searchsorted(times, start_s - tolerance, side="left"))
    stop = len(times) if end_s is None else int(np.searchsorted(times, end_s - tolerance, side="left"))
    return first, stop


def _tolerance(fps: float | None) -> float:
    return 0.5 / fps if fps else 1e-3


def open_video(path: Path):
    """An open PyAV container with a video stream, or an InputError naming `path`."""
    if not path.is_file():
        raise InputError(f"{path}: no such video file")
    try:
        container = av.open(str(path))
    except av.error.FFmpegError as error:
        raise InputError(f"{path}: not a video PyAV can open ({error})") from None
    if not container.streams.video:
        container.close()
        raise InputError(f"{path}: has no video stream")
    return container


# --------------------------------------------------------------------------- the source


class VideoFrames:
    """The frames of a video file, or of the window [start_s, end_s) of it, in presentation order.

    Frame i is the i-th frame shown (of the window). Picklable for Ray: the state is the
    path, the window and the small stream index; the container is opened per `read`, so
    threads and processes never share one. With `expected_frames` (what a dataset's
    metadata declares), the first look at the video checks it has that many, naming the
    episode as `name`.
    """

    def __init__(
        self,
        path: str | Path,
        start_s: float | None = None,
        end_s: float | None = None,
        *,
        seek_cost: float = DEFAULT_SEEK_COST,
        expected_frames: int | None = None,
        name: str | None = None,
    ):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such video file")
        if start_s is not None and end_s is not None and end_s <= start_s:
            raise InputError(f"{self.path}: window end {end_s}s is not after its start {start_s}s")
        self.start_s = start_s
        self.end_s = end_s
        self.seek_cost = seek_cost
        self.expected_frames = expected_frames
        self.name = name or str(self.path)
        self._index: StreamIndex | None = None

    @property
    def index(self) -> StreamIndex:
        if self._index is None:
            with open_video(self.path) as container:
                return self._index_in(container)
        return self._index

    def _index_in(self, container) -> StreamIndex:
        """The stream index, demuxed from the open `container` the first time (one open per read)."""
        if self._index is None:
            index = index_stream(container, self.path, self.start_s, self.end_s)
            if self.expected_frames is not None and index.count != self.expected_frames:
                raise InputError(f"{self.name}: metadata says {self.expected_frames} frames, "
                                 f"the video window has {index.count}")
            self._index = index
        return self._index

    @property
    def fps(self) -> float | None:
        return self.index.fps

    @property
    def timestamps(self) -> np.ndarray:
        """Each frame's time in seconds, as stored in the file (pts x time base)."""
        return self.index.timestamps

    def __len__(self) -> int:
        return self.index.count

    def read(self, indices: Sequence[int]) -> list[np.ndarray]:
        decoded: dict[int, np.ndarray] = {}
        # One reformatter for the whole read, as PyAV advises: `frame.to_ndarray(format=...)`
        # sets up a new colour converter for every frame, 6x the conversion itself at 128 px.
        to_rgb = VideoReformatter()
        with open_video(self.path) as container:
            index = self._index_in(container)
            indices = checked_indices(indices, index.count, self.path)
            if not indices:
                return []
            wanted = sorted({index.first + i for i in indices})
            runs = plan_decode(wanted, index.keyframes, self.seek_cost)
            stream = container.streams.video[0]
            stream.thread_type = "AUTO" if _mean_run_length(runs) >= FRAME_THREADING_MIN_RUN else "SLICE"
            for run in runs:
                self._decode_run(container, stream, run, decoded, to_rgb)
        frames, seen = [], set()
        for i in indices:
            frame = decoded[index.first + i]
            frames.append(frame.copy() if i in seen else frame)
            seen.add(i)
        return frames

    def _decode_run(self, container, stream, run: Run, decoded: dict[int, np.ndarray], to_rgb: VideoReformatter) -> None:
        """Decode `run` into `decoded`; if the seek landed past its start, redo it from the top.

        Seeking to a keyframe's own timestamp lands on it in every container tried, but a
        container with a poor seek index may land later, which would silently skip frames.
        """
        index = self.index
        reached = self._decode_from(container, stream, int(index.pts[run.start]), run.targets, decoded, to_rgb)
        missing = [p for p in run.targets if p not in decoded]
        if missing and reached is not None and reached > run.start:
            self._decode_from(container, stream, int(index.pts[0]), tuple(missing), decoded, to_rgb)
            missing = [p for p in run.targets if p not in decoded]
        if missing:
            raise InputError(f"{self.path}: frame {missing[0] - index.first} could not be decoded (truncated or corrupt video?)")

    def _decode_from(self, container, stream, seek_pts: int, targets: tuple[int, ...], decoded,
                     to_rgb: VideoReformatter) -> int | None:
        """Seek, decode forward converting only `targets`; returns the first position decoded."""
        index = self.index
        wanted, last = set(targets), targets[-1]
        first_reached = None
        container.seek(seek_pts, stream=stream, backward=True)
        for frame in self._frames(container, stream):
            position = index.position_of(frame.pts)
            if position is None:
                continue
            if first_reached is None:
                first_reached = position
            if position in wanted and position not in decoded:
                decoded[position] = to_rgb.reformat(frame, format="rgb24").to_ndarray()
            if position >= last:
                break
        return first_reached

    def _frames(self, container, stream) -> Iterator[av.VideoFrame]:
        try:
            yield from container.decode(stream)
        except av.error.FFmpegError as error:
            raise InputError(f"{self.path}: cannot decode the video ({error})") from None

    def __repr__(self) -> str:
        window = "" if self.start_s is None and self.end_s is None else f", {self.start_s}s-{self.end_s}s"
        return f"VideoFrames({str(self.path)!r}{window})"
