"""Write episodes as a LeRobot dataset on disk (layout v3.0, or v2.1), with PyAV and pyarrow.

Simulated benchmarks and tests need datasets in the layout robot-learning code reads,
without LeRobot's torch-pinned package. This writer produces what LeRobot's own writer
does, for video cameras and numeric per-frame features:

- v3.0: `meta/info.json`, `meta/tasks.parquet`, `meta/episodes/chunk-XXX/file-YYY.parquet`
  (lengths, tasks, global index ranges, per camera the video file and the episode's
  `from_timestamp`/`to_timestamp` in it), episodes packed back to back into
  `data/chunk-XXX/file-YYY.parquet` and `videos/<camera>/chunk-XXX/file-YYY.mp4`, and
  `meta/stats.json` (every feature's pooled min/max/mean/std/count, which LeRobot's training
  normalises with).
- v2.1: `meta/info.json`, `meta/episodes.jsonl`, `meta/tasks.jsonl`,
  `meta/episodes_stats.jsonl`, one `data/chunk-XXX/episode_NNNNNN.parquet` and one
  `videos/chunk-XXX/<camera>/episode_NNNNNN.mp4` per episode.

Videos are H.264, yuv420p, a keyframe every `gop` frames (LeRobot uses 2, which makes
seeking to any frame cheap), frame i at pts i (time base 1/fps). Episodes are streamed:
only one episode's frames are in memory at a time.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Iterable, Literal, Mapping, Sequence

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gvl.errors import InputError

CHUNKS_SIZE = 1000
V3_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
V3_EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V2_DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
V2_VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"


@dataclass(frozen=True)
class EpisodeData:
    """One episode to write: frames per camera key, the task text, optional numeric features.

    `frames[key]` is a (T, H, W, 3) uint8 array (or a sequence of (H, W, 3) arrays); every
    camera has T frames. `features[name]` is a (T,) or (T, D) numeric array, e.g.
    `observation.state`, `action`, `next.reward`, `next.success`.
    """

    frames: Mapping[str, np.ndarray | Sequence[np.ndarray]]
    task: str
    features: Mapping[str, np.ndarray] = field(default_factory=dict)


def write_lerobot_dataset(
    root: str | Path,
    episodes: Iterable[EpisodeData],
    fps: int,
    *,
    layout: Literal["v3.0", "v2.1"] = "v3.0",
    robot_type: str | None = None,
    episodes_per_file: int | None = None,
    gop: int = 2,
    crf: int = 23,
) -> Path:
    """Write `episodes` to a new LeRobot dataset at `root`; returns `root`.

    Camera keys (e.g. `observation.images.top`) come from the first episode; later
    episodes must have the same cameras, frame sizes and features. `episodes_per_file`
    (v3.0) starts a new data/video file after that many episodes (default: one file).
    """
    root = Path(root)
    if (root / "meta" / "info.json").exists():
        raise InputError(f"{root}: already holds a LeRobot dataset (meta/info.json exists)")
    if layout not in ("v3.0", "v2.1"):
        raise InputError(f"unknown LeRobot layout {layout!r}; expected 'v3.0' or 'v2.1'")
    if fps <= 0 or int(fps) != fps:
        raise InputError(f"fps must be a positive integer for mp4 timing, got {fps}")
    writer = (_V3Writer if layout == "v3.0" else _V2Writer)(root, int(fps), gop, crf, episodes_per_file)
    for episode in episodes:
        writer.add(episode)
    writer.finish(robot_type)
    return root


# --------------------------------------------------------------------------- shared pieces


def _as_frames(key: str, frames: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
    array = np.asarray(frames)
    if array.ndim != 4 or array.shape[-1] != 3 or array.dtype != np.uint8 or len(array) == 0:
        raise InputError(f"camera {key!r}: expected non-empty (T, H, W, 3) uint8 frames, got "
                         f"{array.shape} {array.dtype}")
    if array.shape[1] % 2 or array.shape[2] % 2:  # yuv420p needs even sides: repeat the last row/column
        array = np.pad(array, ((0, 0), (0, array.shape[1] % 2), (0, array.shape[2] % 2), (0, 0)), mode="edge")
    return array


class _VideoFile:
    """One open mp4; frames keep counting across the episodes appended to it."""

    def __init__(self, path: Path, fps: int, width: int, height: int, gop: int, crf: int):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.container = av.open(str(path), mode="w")
        self.stream = self.container.add_stream("libx264", rate=fps, options={"g": str(gop), "crf": str(crf)})
        self.stream.width, self.stream.height, self.stream.pix_fmt = width, height, "yuv420p"
        self.stream.time_base = Fraction(1, fps)
        self.frames = 0

    def append(self, frames: np.ndarray) -> None:
        for frame in frames:
            video_frame = av.VideoFrame.from_ndarray(frame, format="rgb24")
            video_frame.pts = self.frames
            self.frames += 1
            for packet in self.stream.encode(video_frame):
                self.container.mux(packet)

    def close(self) -> None:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()


def _feature_spec(name: str, values: np.ndarray) -> dict:
    shape = [1] if values.ndim == 1 else list(values.shape[1:])
    dtype = "bool" if values.dtype == np.bool_ else ("int64" if values.dtype.kind in "iu" else "float32")
    return {"dtype": dtype, "shape": shape, "names": None}


def _feature_column(values: np.ndarray) -> pa.Array:
    """One Parquet column; a feature of shape (1,) is a scalar column, as LeRobot reads it
    (`get_hf_features_from_features`: shape (1,) -> `Value`), not a list of one."""
    if values.dtype == np.bool_:
        return pa.array(values.reshape(len(values)))
    if values.ndim == 1 or values.shape[1:] == (1,):
        return pa.array(values.reshape(len(values)).astype(np.int64 if values.dtype.kind in "iu" else np.float32))
    flat = values.reshape(len(values), -1).astype(np.float32)
    return pa.array(list(flat), type=pa.list_(pa.float32()))


def _frame_table(length: int, fps: int, episode_index: int, start_index: int, task_index: int,
                 features: Mapping[str, np.ndarray]) -> pa.Table:
    frame_index = np.arange(length, dtype=np.int64)
    columns = {name: _feature_column(np.asarray(values)) for name, values in sorted(features.items())}
    columns.update({
        "timestamp": pa.array((frame_index / fps).astype(np.float32)),
        "frame_index": pa.array(frame_index),
        "episode_index": pa.array(np.full(length, episode_index, dtype=np.int64)),
        "index": pa.array(frame_index + start_index),
        "task_index": pa.array(np.full(length, task_index, dtype=np.int64)),
    })
    return pa.table(columns)


def _stats(values: np.ndarray, image: bool) -> dict:
    """LeRobot's per-episode statistics: min/max/mean/std/count (images per channel, 0-1)."""
    if image:
        sample = values[:: max(1, len(values) // 20)].astype(np.float64) / 255.0
        axes, keep = (0, 1, 2), lambda a: a.reshape(3, 1, 1).tolist()
    else:
        sample = values.reshape(len(values), -1).astype(np.float64)
        axes, keep = (0,), lambda a: a.tolist()
    return {"min": keep(sample.min(axis=axes)), "max": keep(sample.max(axis=axes)),
            "mean": keep(sample.mean(axis=axes)), "std": keep(sample.std(axis=axes)), "count": [len(values)]}


def _episode_stats(frames: Mapping[str, np.ndarray], table: pa.Table, features: Mapping[str, np.ndarray]) -> dict:
    """Every feature's statistics for one episode: cameras, the index columns, the numeric features."""
    stats = {key: _stats(array, image=True) for key, array in frames.items()}
    for name in table.column_names:
        if name not in features and name != "task_index":
            stats[name] = _stats(table[name].to_numpy(), image=False)
    stats.update({name: _stats(np.asarray(v, dtype=np.float64), image=False) for name, v in features.items()})
    stats["task_index"] = _stats(table["task_index"].to_numpy(), image=False)
    return stats


def _aggregate_stats(episodes: Sequence[dict]) -> dict:
    """The dataset's statistics from its episodes' (LeRobot's meta/stats.json): pooled mean and std."""
    out = {}
    for name in episodes[0]:
        parts = [e[name] for e in episodes]
        counts = np.array([p["count"][0] for p in parts], dtype=np.float64)
        means = np.array([p["mean"] for p in parts], dtype=np.float64)
        stds = np.array([p["std"] for p in parts], dtype=np.float64)
        weights = (counts / counts.sum()).reshape(-1, *([1] * (means.ndim - 1)))
        mean = (weights * means).sum(axis=0)
        var = (weights * (stds ** 2 + (means - mean) ** 2)).sum(axis=0)
        out[name] = {"min": np.min([p["min"] for p in parts], axis=0).tolist(),
                     "max": np.max([p["max"] for p in parts], axis=0).tolist(),
                     "mean": mean.tolist(), "std": np.sqrt(var).tolist(), "count": [int(counts.sum())]}
    return out


class _Writer:
    """What both layouts share: schema checks, task numbering, info.json."""

    version = ""

    def __init__(self, root: Path, fps: int, gop: int, crf: int, episodes_per_file: int | None):
        self.root, self.fps, self.gop, self.crf = root, fps, gop, crf
        self.episodes_per_file = episodes_per_file
        self.tasks: dict[str, int] = {}
        self.cameras: dict[str, tuple[int, int]] | None = None
        self.feature_specs: dict[str, dict] | None = None
        self.total_frames = 0
        self.total_episodes = 0

    def _check(self, episode: EpisodeData) -> tuple[dict[str, np.ndarray], int]:
        frames = {key: _as_frames(key, episode.frames[key]) for key in sorted(episode.frames)}
        if not frames:
            raise InputError(f"episode {self.total_episodes}: no camera frames")
        lengths = {len(f) for f in frames.values()} | {len(np.asarray(v)) for v in episode.features.values()}
        if len(lengths) != 1:
            raise InputError(f"episode {self.total_episodes}: cameras and features differ in length {sorted(lengths)}")
        shapes = {key: (f.shape[1], f.shape[2]) for key, f in frames.items()}
        specs = {name: _feature_spec(name, np.asarray(v)) for name, v in episode.features.items()}
        if self.cameras is None:
            self.cameras, self.feature_specs = shapes, specs
        elif shapes != self.cameras or specs != self.feature_specs:
            raise InputError(f"episode {self.total_episodes}: cameras, frame sizes or features differ from episode 0")
        return frames, lengths.pop()

    def _task_index(self, task: str) -> int:
        return self.tasks.setdefault(task, len(self.tasks))

    def _info(self, robot_type: str | None, extra: dict) -> dict:
        features = {}
        for key, (height, width) in (self.cameras or {}).items():
            features[key] = {
                "dtype": "video", "shape": [height, width, 3], "names": ["height", "width", "channels"],
                "info": {"video.height": height, "video.width": width, "video.codec": "h264",
                         "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": self.fps,
                         "video.channels": 3, "has_audio": False},
            }
        features.update(self.feature_specs or {})
        for name, dtype in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                            ("index", "int64"), ("task_index", "int64")):
            features[name] = {"dtype": dtype, "shape": [1], "names": None}
        return {
            "codebase_version": self.version, "robot_type": robot_type, "total_episodes": self.total_episodes,
            "total_frames": self.total_frames, "total_tasks": len(self.tasks), "chunks_size": CHUNKS_SIZE,
            "fps": self.fps, "splits": {"train": f"0:{self.total_episodes}"}, **extra, "features": features,
        }

    def _write_info(self, info: dict) -> None:
        (self.root / "meta").mkdir(parents=True, exist_ok=True)
        (self.root / "meta" / "info.json").write_text(json.dumps(info, indent=4))


# --------------------------------------------------------------------------- v3.0


class _V3Writer(_Writer):
    version = "v3.0"

    def __init__(self, *args):
        super().__init__(*args)
        self.file_index = -1
        self.videos: dict[str, _VideoFile] = {}
        self.data: pq.ParquetWriter | None = None
        self.in_file = 0
        self.rows: list[dict] = []
        self.episode_stats: list[dict] = []

    def _open_file(self, schema: pa.Schema) -> None:
        self._close_file()
        self.file_index += 1
        chunk, file = divmod(self.file_index, CHUNKS_SIZE)
        path = self.root / V3_DATA_PATH.format(chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.data = pq.ParquetWriter(path, schema)
        for key, (height, width) in self.cameras.items():
            video = self.root / V3_VIDEO_PATH.format(video_key=key, chunk_index=chunk, file_index=file)
            self.videos[key] = _VideoFile(video, self.fps, width, height, self.gop, self.crf)
        self.in_file = 0

    def _close_file(self) -> None:
        if self.data is not None:
            self.data.close()
        for video in self.videos.values():
            video.close()
        self.data, self.videos = None, {}

    def add(self, episode: EpisodeData) -> None:
        frames, length = self._check(episode)
        index = self.total_episodes
        task_index = self._task_index(episode.task)
        table = _frame_table(length, self.fps, index, self.total_frames, task_index, episode.features)
        if self.data is None or (self.episodes_per_file and self.in_file >= self.episodes_per_file):
            self._open_file(table.schema)
        chunk, file = divmod(self.file_index, CHUNKS_SIZE)
        row = {"episode_index": index, "tasks": [episode.task], "length": length,
               "data/chunk_index": chunk, "data/file_index": file,
               "dataset_from_index": self.total_frames, "dataset_to_index": self.total_frames + length}
        for key, video in self.videos.items():
            start = video.frames / self.fps
            video.append(frames[key])
            row.update({f"videos/{key}/chunk_index": chunk, f"videos/{key}/file_index": file,
                        f"videos/{key}/from_timestamp": start, f"videos/{key}/to_timestamp": start + length / self.fps})
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
        self.episode_stats.append(_episode_stats(frames, table, episode.features))
        self.data.write_table(table)
        self.rows.append(row)
        self.in_file += 1
        self.total_episodes += 1
        self.total_frames += length

    def finish(self, robot_type: str | None) -> None:
        self._close_file()
        if not self.total_episodes:
            raise InputError(f"{self.root}: no episodes to write")
        episodes = self.root / V3_EPISODES_PATH.format(chunk_index=0, file_index=0)
        episodes.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(self.rows), episodes)
        # LeRobot reads tasks.parquet with pandas, the task text as the index.
        tasks = pa.table({"task_index": pa.array(list(self.tasks.values()), pa.int64()),
                          "task": pa.array(list(self.tasks))})
        pandas_meta = {"index_columns": ["task"], "column_indexes": [], "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None}],
            "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0"}
        pq.write_table(tasks.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()}),
                       self.root / "meta" / "tasks.parquet")
        # LeRobot's training normalises with these (it refuses a v3.0 dataset without them).
        (self.root / "meta" / "stats.json").write_text(json.dumps(_aggregate_stats(self.episode_stats), indent=2))
        self._write_info(self._info(robot_type, {
            "data_files_size_in_mb": 100, "video_files_size_in_mb": 500,
            "data_path": V3_DATA_PATH, "video_path": V3_VIDEO_PATH if self.cameras else None}))


# --------------------------------------------------------------------------- v2.1


class _V2Writer(_Writer):
    version = "v2.1"

    def __init__(self, *args):
        super().__init__(*args)
        meta = self.root / "meta"
        meta.mkdir(parents=True, exist_ok=True)
        self.episodes_file = open(meta / "episodes.jsonl", "w")
        self.stats_file = open(meta / "episodes_stats.jsonl", "w")

    def add(self, episode: EpisodeData) -> None:
        frames, length = self._check(episode)
        index = self.total_episodes
        chunk = index // CHUNKS_SIZE
        task_index = self._task_index(episode.task)
        table = _frame_table(length, self.fps, index, self.total_frames, task_index, episode.features)
        path = self.root / V2_DATA_PATH.format(episode_chunk=chunk, episode_index=index)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)
        for key, array in frames.items():
            video = _VideoFile(self.root / V2_VIDEO_PATH.format(episode_chunk=chunk, video_key=key, episode_index=index),
                               self.fps, array.shape[2], array.shape[1], self.gop, self.crf)
            video.append(array)
            video.close()
        stats = _episode_stats(frames, table, episode.features)
        self.episodes_file.write(json.dumps({"episode_index": index, "tasks": [episode.task], "length": length}) + "\n")
        self.stats_file.write(json.dumps({"episode_index": index, "stats": stats}) + "\n")
        self.total_episodes += 1
        self.total_frames += length

    def finish(self, robot_type: str | None) -> None:
        self.episodes_file.close()
        self.stats_file.close()
        if not self.total_episodes:
            raise InputError(f"{self.root}: no episodes to write")
        with open(self.root / "meta" / "tasks.jsonl", "w") as f:
            for task, index in self.tasks.items():
                f.write(json.dumps({"task_index": index, "task": task}) + "\n")
        chunks = math.ceil(self.total_episodes / CHUNKS_SIZE)
        self._write_info(self._info(robot_type, {
            "total_chunks": chunks, "total_videos": self.total_episodes * len(self.cameras or {}),
            "data_path": V2_DATA_PATH, "video_path": V2_VIDEO_PATH if self.cameras else None}))
