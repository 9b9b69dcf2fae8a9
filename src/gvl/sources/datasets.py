"""Datasets of many episodes: one `open_dataset` for every layout, chosen by what the path is.

Each layout's loader is a `gvl.sources.episodes.EpisodeDataset` in its own module, imported
here only when its layout is asked for; the loaders never import this factory (no cycle).
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Sequence

from gvl.errors import InputError
from gvl.sources.cameras import CameraLayout
from gvl.sources.episodes import EpisodeDataset
from gvl.text import checked_text

def reopen_dataset(open_args: dict[str, Any], **changes: Any) -> EpisodeDataset:
    """The dataset an `EpisodeDataset.open_args` describes, opened again (in a worker process, on a
    Ray actor), with `changes` to its options. A dataset class of its own (a `gvl sim generate`
    folder, with its labels and reference goals) gives itself as `opener` (it pickles by
    reference), so a worker does not read it as the plain LeRobot set underneath."""
    options = {**open_args, **changes}
    return options.pop("opener", open_dataset)(**options)


def open_dataset(
    source: str | Path,
    *,
    episodes: str | Sequence[int] | None = None,
    cameras: Sequence[str] | None = None,
    camera_layout: CameraLayout = "row",
    task: str | None = None,
) -> EpisodeDataset:
    """The episodes at `source`: a LeRobot dataset folder (or a hub repo id), an HDF5 file or
    folder of them (ALOHA/ACT, robomimic), an RLDS/TFDS builder folder, or a manifest
    (.csv/.jsonl). `cameras` picks camera keys (several are tiled per `camera_layout`);
    `task` overrides the task text where the source has none.
    """
    checked_text(str(source), "dataset path")
    checked_text(task, "--task")
    path = Path(str(source)).expanduser()
    options: dict[str, Any] = {"episodes": episodes, "cameras": list(cameras) if cameras else None,
                               "camera_layout": camera_layout, "task": task}
    if path.is_file() and path.suffix.lower() in (".csv", ".jsonl"):
        from gvl.sources.manifest import ManifestDataset

        return ManifestDataset(path, **options)
    if (path.is_file() and path.suffix.lower() in (".hdf5", ".h5")) or (path.is_dir() and _has_hdf5(path)):
        from gvl.sources.hdf5 import HDF5Dataset

        return HDF5Dataset(path, **options)
    if path.is_dir() and (path / "meta" / "info.json").is_file():
        from gvl.sources.lerobot import LeRobotEpisodes

        return LeRobotEpisodes(path, **options)
    if path.is_dir() and (path / "dataset_info.json").is_file() or (path.is_dir() and any(path.glob("*/dataset_info.json"))):
        from gvl.sources.rlds import RLDSDataset

        return RLDSDataset(path, **options)
    if not path.exists() and re.fullmatch(r"[\w.-]+/[\w.-]+", str(source)):
        from gvl.sources.lerobot import LeRobotEpisodes, download_hub_dataset

        return LeRobotEpisodes(download_hub_dataset(str(source)), **options)
    if not path.exists():
        raise InputError(f"{source}: no such file or folder (nor a hub repo id)")
    raise InputError(
        f"{source}: not a dataset gvl can read: expected a LeRobot folder (meta/info.json), .hdf5/.h5 "
        "file(s), an RLDS builder folder (dataset_info.json) or a manifest (.csv, .jsonl)")


def _has_hdf5(folder: Path) -> bool:
    return any(p.suffix.lower() in (".hdf5", ".h5") for p in folder.iterdir() if p.is_file())
