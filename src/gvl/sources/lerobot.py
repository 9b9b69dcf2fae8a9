"""Episodes of a LeRobot dataset on disk: layouts v2.0/v2.1 and v3.0, read without LeRobot.

- v2.x: `meta/episodes.jsonl` lists each episode's tasks and length; each episode has
  its own mp4 per camera (`video_path` in info.json, formatted with `episode_chunk`,
  `video_key`, `episode_index`). Global frame indices run over episodes in order.
- v3.0: `meta/episodes/chunk-*/file-*.parquet` holds per episode its length, tasks,
  `dataset_from_index`, and per camera the video file (`videos/<key>/chunk_index`,
  `file_index`) and the episode's window in it (`from_timestamp`, `to_timestamp`):
  several episodes share one mp4.

An episode's frames are the camera video's frames inside its window; the length the
metadata declares is checked against the video when frames are read, so an episode
boundary that is off by one frame is an error, not a silent shift.
"""
from __future__ import annotations

import string
from pathlib import Path
from typing import Any, Sequence

import pyarrow.parquet as pq
import pydantic

from gvl.errors import InputError
from gvl.sources.cameras import CameraLayout, choose_cameras, combined
from gvl.sources.episodes import EpisodeDataset
from gvl.sources.records import read_records
from gvl.sources.video import VideoFrames
from gvl.types import FrameSource, Trajectory

_V3_COLUMNS = ("episode_index", "tasks", "length", "dataset_from_index")
# The keys each layout formats `video_path` with.
_TEMPLATE_KEYS = {"v2": {"episode_chunk", "video_key", "episode_index"}, "v3": {"video_key", "chunk_index", "file_index"}}


class Feature(pydantic.BaseModel):
    model_config = pydantic.ConfigDict(extra="allow")

    dtype: str


class Info(pydantic.BaseModel):
    """The fields of `meta/info.json` gvl reads, checked once when the dataset is opened,
    so a broken file fails naming the field instead of as a traceback (or an error row
    per episode) far from it. Other fields are kept but not checked."""

    model_config = pydantic.ConfigDict(extra="allow")

    codebase_version: str
    fps: pydantic.PositiveFloat
    features: dict[str, Feature]
    video_path: str | None = None
    chunks_size: pydantic.PositiveInt = 1000

    @pydantic.model_validator(mode="after")
    def _known_layout(self) -> "Info":
        if self.layout not in _TEMPLATE_KEYS:
            raise ValueError(f"codebase_version {self.codebase_version!r} is not one gvl reads (v2.0, v2.1, v3.0)")
        if any(f.dtype == "video" for f in self.features.values()):
            if not self.video_path:
                raise ValueError("video_path is missing but the dataset has video features")
            try:
                keys = {name for _, name, _, _ in string.Formatter().parse(self.video_path) if name is not None}
            except ValueError as exc:
                raise ValueError(f"video_path {self.video_path!r} is not a path template ({exc})") from None
            unknown = keys - _TEMPLATE_KEYS[self.layout]
            if unknown:
                raise ValueError(f"video_path {self.video_path!r} names {sorted(unknown)}, which a {self.layout} "
                                 f"dataset does not define (it has {sorted(_TEMPLATE_KEYS[self.layout])})")
        return self

    @property
    def layout(self) -> str:
        return self.codebase_version[:2]


def read_info(path: Path) -> Info:
    """`meta/info.json`, validated; an InputError naming the file and the first bad field."""
    try:
        return Info.model_validate_json(path.read_bytes())
    except OSError as exc:
        raise InputError(f"{path}: unreadable ({exc.strerror or exc})") from None
    except pydantic.ValidationError as exc:
        error = exc.errors()[0]
        field = ".".join(str(part) for part in error["loc"]) or "(the file)"
        raise InputError(f"{path}: field `{field}`: {error['msg']}"
                         + (f" (got {error['input']!r})" if error["type"] != "json_invalid" and field != "(the file)"
                            and not isinstance(error["input"], (dict, list)) else "")) from None


class EpisodeFrames:
    """One camera's frames of one episode, with the length the metadata declares.

    `len` answers from the metadata (no file is opened to list a dataset); the video
    checks it agrees when it is first opened to read (`VideoFrames(expected_frames=...)`).
    """

    def __init__(self, video: VideoFrames, length: int):
        self.video, self.length = video, length

    def __len__(self) -> int:
        return self.length

    def read(self, indices: Sequence[int]) -> list:
        return self.video.read(indices)


class LeRobotEpisodes(EpisodeDataset):
    """A LeRobot dataset folder; `cameras` are video feature keys (default: the first)."""

    def __init__(self, root: str | Path, *, episodes=None, cameras: Sequence[str] | None = None,
                 camera_layout: CameraLayout = "row", task: str | None = None):
        self.root = Path(root)
        self.source = str(self.root)
        self.name = self.root.name
        info_path = self.root / "meta" / "info.json"
        self.info = read_info(info_path)
        self.version = self.info.codebase_version
        self.fps = self.info.fps
        video_keys = [k for k, f in self.info.features.items() if f.dtype == "video"]
        if not video_keys:
            raise InputError(f"{info_path}: no video features (image-in-parquet datasets are not supported)")
        self.cameras = choose_cameras(cameras, video_keys, self.root, "video keys")
        self.camera_layout = camera_layout
        self.task_override = task
        self._episodes = self._read_v3_episodes() if self.info.layout == "v3" else self._read_v2_episodes()
        super().__init__(sorted(self._episodes), episodes,
                         {"source": self.source, "episodes": episodes, "cameras": self.cameras,
                          "camera_layout": camera_layout, "task": task})

    # ------------------------------------------------------------------ metadata

    def _read_v2_episodes(self) -> dict[int, dict[str, Any]]:
        path = self.root / "meta" / "episodes.jsonl"
        rows = []
        for line, row in read_records(path, json_lines=True):
            try:
                rows.append((int(row["episode_index"]), int(row["length"]), list(row.get("tasks") or [])))
            except (KeyError, TypeError, ValueError, AttributeError) as exc:
                raise InputError(f"{path} line {line}: not an episode record ({type(exc).__name__}: {exc})") from None
        episodes, start = {}, 0
        for index, length, tasks in sorted(rows):
            episodes[index] = {"tasks": tasks, "length": length, "from": start}
            start += length
        return episodes

    def _read_v3_episodes(self) -> dict[int, dict[str, Any]]:
        files = sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise InputError(f"{self.root}/meta/episodes: no episode metadata files")
        wanted = list(_V3_COLUMNS)
        for key in self.cameras:
            wanted += [f"videos/{key}/chunk_index", f"videos/{key}/file_index",
                       f"videos/{key}/from_timestamp", f"videos/{key}/to_timestamp"]
        episodes = {}
        for path in files:
            try:
                table = pq.read_table(path, columns=wanted)
            except Exception as exc:  # pyarrow raises several types for a missing column or a bad file
                raise InputError(f"{path}: not LeRobot v3.0 episode metadata ({exc})") from exc
            for row in table.to_pylist():
                episodes[int(row["episode_index"])] = {
                    "tasks": list(row["tasks"] or []), "length": int(row["length"]),
                    "from": int(row["dataset_from_index"]),
                    "videos": {key: (int(row[f"videos/{key}/chunk_index"]), int(row[f"videos/{key}/file_index"]),
                                     float(row[f"videos/{key}/from_timestamp"]), float(row[f"videos/{key}/to_timestamp"]))
                               for key in self.cameras},
                }
        return episodes

    # ------------------------------------------------------------------ episodes

    def _camera_frames(self, index: int, key: str) -> FrameSource:
        meta = self._episodes[index]
        template = self.info.video_path
        name = f"{self.root} episode {index} camera {key}"
        if self.version.startswith("v3"):
            chunk, file, start, end = meta["videos"][key]
            path = self.root / template.format(video_key=key, chunk_index=chunk, file_index=file)
            window = {"start_s": start, "end_s": end}
        else:
            chunk = index // self.info.chunks_size
            path = self.root / template.format(episode_chunk=chunk, video_key=key, episode_index=index)
            window = {}
        if not path.is_file():
            raise InputError(f"{name}: video {path} is missing")
        return EpisodeFrames(VideoFrames(path, **window, expected_frames=meta["length"], name=name), meta["length"])

    def episode(self, index: int) -> Trajectory:
        if index not in self._episodes:
            raise InputError(f"{self.root}: no episode {index}")
        meta = self._episodes[index]
        views = [self._camera_frames(index, key) for key in self.cameras]
        frames = combined(views, self.cameras, self.camera_layout)
        task = self.task_override or ("; ".join(meta["tasks"]) if meta["tasks"] else None)
        return Trajectory(
            id=f"{self.name}/episode_{index:06d}", frames=frames, task=task, fps=self.fps,
            metadata={"episode_index": index, "dataset": self.name, "source": self.source,
                      "index_offset": meta["from"], "cameras": list(self.cameras), "codebase_version": self.version},
        )


def download_hub_dataset(repo_id: str) -> Path:
    """A hub dataset's files in the local Hugging Face cache (needs network and `huggingface_hub`)."""
    try:
        from huggingface_hub import snapshot_download
    except ImportError as exc:
        raise InputError(f"{repo_id}: reading a hub dataset needs `pip install huggingface_hub`") from exc
    try:
        return Path(snapshot_download(repo_id, repo_type="dataset"))
    except Exception as exc:  # offline, unknown repo, gated: all mean "not here"
        raise InputError(f"{repo_id}: could not fetch from the Hugging Face hub ({type(exc).__name__}: {exc}); "
                         "download it where the network allows and pass the folder") from exc
