"""Read the recorded Gemini trajectories of ../shared/data/gvl_site for tests and benchmarks."""
from __future__ import annotations

import base64
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.stats import spearmanr


@dataclass
class Recorded:
    name: str
    frames: list[np.ndarray]  # time order
    values: list[float]  # Gemini's percentages, time order
    descriptions: list[str]

    @property
    def task(self) -> str:
        """A task text from the file name (the recordings keep no instruction): `close laptop`, ..."""
        name = self.name.replace("aloha_overhead_cam_", "").split("_example")[0]
        return name.replace("-", " ").replace("_", " ")

    @property
    def voc(self) -> float:
        return float(spearmanr(self.values, np.arange(len(self.values))).statistic)

    def export(self, folder: Path) -> Path:
        """Write the frames as numbered JPEGs in time order; returns the folder."""
        folder.mkdir(parents=True, exist_ok=True)
        for i, frame in enumerate(self.frames):
            Image.fromarray(frame).save(folder / f"frame_{i}.jpg", quality=95)
        return folder


def load_recorded(path: Path) -> Recorded:
    data = json.loads(path.read_text())
    frames = sorted(data["frames"], key=lambda f: int(f["frame_id"]))
    images = [
        np.asarray(Image.open(io.BytesIO(base64.b64decode(f["frame"].split(",", 1)[1]))).convert("RGB"))
        for f in frames
    ]
    return Recorded(path.stem, images, [float(f["number"]) for f in frames],
                    [f.get("frame_description", "") for f in frames])


def recorded_files(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.json"))
