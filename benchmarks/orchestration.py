"""Benchmark 1, orchestration: does `gvl score` keep a slow API saturated?

N=200 trajectories (frames of ../shared/data/gvl_site, cycled) are scored with the GVL
estimator through `gvl score` against `replay_vlm.py --latency 0.5` at concurrency 32,
with the response cache off, so every episode is one real HTTP request that takes half a
second. The ideal wall time is N x latency / concurrency; the printed ratio is the
measured wall time over it (target <= 1.15). A warm-up run of 2 episodes (imports,
connection pool) is excluded, as is writing the dataset.

    .venv/bin/python benchmarks/orchestration.py [--episodes 200] [--latency 0.5] [--concurrency 32]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.gvl_site import load_recorded, recorded_files  # noqa: E402
from tests.replay import DATA, SHARED, TOOL, start_replay  # noqa: E402


def write_manifest(folder: Path, episodes: int, frames_per_episode: int) -> Path:
    """Small frame folders, one per recorded trajectory, and a manifest cycling through them."""
    recordings = [load_recorded(p) for p in recorded_files(DATA)]
    for rec in recordings:
        target = folder / rec.name
        target.mkdir(parents=True)
        for k in np.linspace(0, len(rec.frames) - 1, frames_per_episode).round().astype(int):
            Image.fromarray(rec.frames[k]).resize((96, 96)).save(target / f"{k:03d}.jpg", quality=90)
    rows = [f"{recordings[i % len(recordings)].name},{recordings[i % len(recordings)].name}" for i in range(episodes)]
    manifest = folder / "manifest.csv"
    manifest.write_text("path,task\n" + "\n".join(rows) + "\n")
    return manifest


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--latency", type=float, default=0.5)
    parser.add_argument("--concurrency", type=int, default=32)
    parser.add_argument("--frames", type=int, default=2,
                        help="frames per trajectory: few and small, the replay server's CPU per image is not measured")
    parser.add_argument("--image-size", type=int, default=48)
    args = parser.parse_args()
    if not TOOL.exists():
        sys.exit(f"needs {SHARED} (the replay server and its recordings)")

    from gvl.cli import main as gvl

    server = start_replay("--latency", str(args.latency))
    base_url = server.base_url
    try:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            manifest = write_manifest(tmp / "data", args.episodes, args.frames)
            common = [str(manifest), "--backend", "openai", "--model", "replay-gemini", "--base-url", base_url,
                      "--num-frames", str(args.frames), "--image-size", str(args.image_size), "--no-cache", "--no-progress",
                      "--concurrency", str(args.concurrency)]
            gvl(["score", *common, "--episodes", "0:2", "--output", str(tmp / "warmup")])
            start = time.perf_counter()
            code = gvl(["score", *common, "--output", str(tmp / "run")])
            wall = time.perf_counter() - start
            assert code == 0
            loop = json.loads((tmp / "run" / "summary.json").read_text())["wall_seconds"]
    finally:
        server.stop()
    ideal = args.episodes * args.latency / args.concurrency
    print(f"orchestration: {args.episodes} episodes, latency {args.latency} s, concurrency {args.concurrency}: "
          f"wall {wall:.2f} s (scoring loop {loop:.2f} s, the rest opening the dataset and writing the outputs), "
          f"ideal {ideal:.2f} s, ratio {wall / ideal:.3f} (target <= 1.15)")


if __name__ == "__main__":
    main()
