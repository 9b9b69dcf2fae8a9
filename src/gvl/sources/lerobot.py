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

import json
from pathlib import Path
from typing import Any, Sequence

import pyarrow.parquet as pq

from gvl.errors import InputError
from gvl.sources.cameras import choose_cameras, combined
from gvl.sources.datasets import EpisodeDataset
from gvl.sources.records import read_records
from gvl.sources.video import VideoFrames
from gvl.types import FrameSource, Trajectory

_V3_COLUMNS = ("episode_index", "tasks", "length", "dataset_from_index")


class EpisodeFrames:
    """One camera's frames of one episode, with the length the metadata declares.

    `len` answers from the metadata (no file is opened to list a dataset); `read` checks
    the video agrees before returning frames.
    """

    def __init__(self, video: VideoFrames, length: int, name: str):
        self.video, self.length, self.name = video, length, name
        self._checked = False

    def __len__(self) -> int:
        return self.length

    def read(self, indices: Sequence[int]) -> list:
        if not self._checked:
            found = len(self.video)
            if found != self.length:
                raise InputError(f"{self.name}: metadata says {self.length} frames, the video window has {found}")
            self._checked = True
        return self.video.read(indices)


class LeRobotEpisodes(EpisodeDataset):
    """A LeRobot dataset folder; `cameras` are video feature keys (default: the first)."""

    def __init__(self, root: str | Path, *, episodes=None, cameras: Sequence[str] | None = None,
                 camera_layout: str = "row", task: str | None = None):
        self.root = Path(root)
        self.source = str(self.root)
        self.name = self.root.name
        info_path = self.root / "meta" / "info.json"
        try:
            self.info = json.loads(info_path.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{info_path}: unreadable ({exc})") from exc
        self.version = str(self.info.get("codebase_version", ""))
        self.fps = float(self.info["fps"])
        features = self.info.get("features", {})
        video_keys = [k for k, f in features.items() if f.get("dtype") == "video"]
        if not video_keys:
            raise InputError(f"{info_path}: no video features (image-in-parquet datasets are not supported)")
        self.cameras = choose_cameras(cameras, video_keys, self.root, "video keys")
        self.camera_layout = camera_layout
        self.task_override = task
        if self.version.startswith("v3"):
            self._episodes = self._read_v3_episodes()
        elif self.version.startswith("v2"):
            self._episodes = self._read_v2_episodes()
        else:
            raise InputError(f"{info_path}: unsupported codebase_version {self.version!r} (v2.0, v2.1, v3.0 are)")
        super().__init__(sorted(self._episodes), episodes,
                         {"source": self.source, "episodes": episodes, "cameras": self.cameras,
                          "camera_layout": camera_layout, "task": task})

    # ------------------------------------------------------------------ metadata

    def _read_v2_episodes(self) -> dict[int, dict[str, Any]]:
        path = self.root / "meta" / "episodes.jsonl"
        rows = [row for _, row in read_records(path, json_lines=True)]
        episodes, start = {}, 0
        for row in sorted(rows, key=lambda r: int(r["episode_index"])):
            index, length = int(row["episode_index"]), int(row["length"])
            episodes[index] = {"tasks": list(row.get("tasks") or []), "length": length, "from": start}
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
        template = self.info["video_path"]
        name = f"{self.root} episode {index} camera {key}"
        if self.version.startswith("v3"):
            chunk, file, start, end = meta["videos"][key]
            path = self.root / template.format(video_key=key, chunk_index=chunk, file_index=file)
            video = VideoFrames(path, start_s=start, end_s=end)
        else:
            chunk = index // int(self.info.get("chunks_size", 1000))
            path = self.root / template.format(episode_chunk=chunk, video_key=key, episode_index=index)
            video = VideoFrames(path)
        if not path.is_file():
            raise InputError(f"{name}: video {path} is missing")
        return EpisodeFrames(video, meta["length"], name)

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
                      "index_offset": meta["from"], "cameras": list(self.cameras), "layout": self.version},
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
