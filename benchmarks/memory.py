"""Benchmark 3, memory: is peak RSS of `gvl score` flat in the number of episodes?

Scores 10 and then 1,000 episodes, each run in a fresh process, with the GVL estimator
over the real OpenAI protocol against a local server (tests/openai_server.py, answering
every frame label it is shown), response cache off. The source is a manifest whose rows
cycle over a few small image folders, so the dataset costs nothing to build; what grows
is the number of episodes streamed through the executor, the journal and the final
Parquet files. Prints both peaks and their ratio (target: within 1.2x).

    .venv/bin/python benchmarks/memory.py [--small 10] [--large 1000] [--concurrency 32]
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.openai_server import OpenAIServer, ok  # noqa: E402

# Runs in the child: score, then report the peak resident set size (kB on Linux).
CHILD = """
import json, resource, sys
from gvl.cli import main
code = main(sys.argv[1:])
print(json.dumps({"code": code, "peak_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def answer_every_label(request):
    labels = [int(n) for text in request.texts for n in re.findall(r"Frame\s*(\d+)\s*:\s*$", text)]
    return ok("\n".join(f"Frame {n}: Frame Description: -, Task Completion Percentages: {(7 * n) % 100}%"
                        for n in labels), usage=(800, 40))


def write_manifest(folder: Path, episodes: int, folders: int = 8, frames: int = 12) -> Path:
    rng = np.random.default_rng(0)
    for f in range(folders):
        target = folder / f"ep{f}"
        target.mkdir(parents=True)
        for t in range(frames):
            Image.fromarray(rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)).save(target / f"{t}.png")
    manifest = folder / "manifest.jsonl"
    manifest.write_text("".join(json.dumps({"path": f"ep{i % folders}", "task": "stack the cups",
                                            "success": i % 3 == 0}) + "\n" for i in range(episodes)))
    return manifest


def peak_rss(manifest: Path, episodes: int, out: Path, base_url: str, concurrency: int) -> tuple[int, float]:
    argv = ["score", str(manifest), "--episodes", f"0:{episodes}", "--output", str(out), "--backend", "openai",
            "--model", "gpt-4o-mini", "--base-url", base_url, "--num-frames", "8", "--image-size", "64",
            "--no-cache", "--no-progress", "--concurrency", str(concurrency)]
    result = subprocess.run([sys.executable, "-c", CHILD, *argv], capture_output=True, text=True,
                            env={"OPENAI_API_KEY": "unused", "PATH": "/usr/bin:/bin"}, check=True)
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["code"] == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == episodes and summary["failed"] == 0, summary
    return report["peak_kb"], summary["wall_seconds"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--small", type=int, default=10)
    parser.add_argument("--large", type=int, default=1000)
    parser.add_argument("--concurrency", type=int, default=32)
    args = parser.parse_args()
    with OpenAIServer(answer_every_label) as server, tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        manifest = write_manifest(tmp / "data", args.large)
        small, small_wall = peak_rss(manifest, args.small, tmp / "small", server.base_url, args.concurrency)
        large, large_wall = peak_rss(manifest, args.large, tmp / "large", server.base_url, args.concurrency)
    print(f"memory: peak RSS {small / 1024:.1f} MB for {args.small} episodes ({small_wall:.1f} s), "
          f"{large / 1024:.1f} MB for {args.large} episodes ({large_wall:.1f} s): "
          f"ratio {large / small:.3f} (target <= 1.2)")


if __name__ == "__main__":
    main()
