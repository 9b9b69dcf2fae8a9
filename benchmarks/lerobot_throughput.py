"""Benchmark, throughput on LeRobot data: does `gvl score` keep the pipe full on real-shaped AV1 episodes?

A LeRobot v2.1 dataset is written by LeRobot's own writer (`LeRobotDataset.create`,
`add_frame`, `save_episode`: AV1 through libsvtav1, a keyframe every 2 frames, crf 30 —
LeRobot's defaults) at 640x480 (`--size`), 30 fps, from the real robot frames of
../shared/data/gvl_site cross-faded into motion. `gvl score` then scores it with the GVL
estimator as a user would (30 frames per episode, sent at 512 px, cache off) against a
model with a fixed latency and no capacity limit (`latency_server.py`, which decodes
no image, and sets TCP_NODELAY as real servers do), at concurrency 16 and 32 with episodes
prepared by one thread per core — each with the default adaptive limit (slow start from
16 requests) and with `--fixed-concurrency` (the pipe alone) — and at 32 by one
process per core (`--prepare-in`), each run a fresh process and a fresh server.

References, from the same run:
- the floor: max(latency x episodes / concurrency, CPU seconds of preparation x
  episodes / cores), with the CPU seconds per episode (open, decode, resize, JPEG)
  measured by preparing every episode one after another (a sample of the first 24 read
  10-25% low here: episodes differ);
- a bare client: the same requests, built beforehand, POSTed by an httpx thread pool
  at the same concurrency;
- preparation of the same episodes by one thread per core and by one process per core
  (do threads suffice, or is a process pool needed?).
Reported: the scoring loop's wall (summary.json's `wall_seconds`: from the client built
to the last row journaled, as the bare client is timed) and the process's, over the floor and
over the bare client; requests in flight over time (mean, 10th percentile) as the
server saw them; peak RSS (the process and its preparing processes) for the whole
dataset against a fifth of it.

    .venv/bin/python benchmarks/lerobot_throughput.py [--episodes 250] [--frames 60] [--size 640x480]
        [--num-frames 30] [--image-size 512] [--latency 0.4]
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.gvl_site import load_recorded, recorded_files  # noqa: E402
from tests.replay import DATA, SHARED  # noqa: E402

CAMERA = "observation.images.top"
FIXED = "--fixed-concurrency"  # the pipe alone: no slow start, no adaptive limit
MODEL = "bench-model"
# As a user's install runs: this machine sets PYTHONDONTWRITEBYTECODE, which makes every start-up
# compile gvl and its dependencies from source again (seconds, in the scoring loop's imports too).
USER_ENV = {**{k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}, "OPENAI_API_KEY": "unused"}


def write_dataset(root: Path, episodes: int, frames: int, size: tuple[int, int]) -> None:
    """`episodes` episodes of `frames` frames each, written by LeRobot itself."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from gvl.scheduling import keep_scheduling

    recordings = [load_recorded(p) for p in recorded_files(DATA)]
    features = {CAMERA: {"dtype": "video", "shape": (size[1], size[0], 3), "names": ["height", "width", "channels"]},
                "observation.state": {"dtype": "float32", "shape": (2,), "names": None}}
    with keep_scheduling():  # libsvtav1 as root switches this thread to real-time scheduling
        dataset = LeRobotDataset.create("bench/av1", fps=30, root=root, features=features, use_videos=True,
                                        image_writer_threads=2)
        for e in range(episodes):
            rec = recordings[e % len(recordings)]
            keys = [np.asarray(Image.fromarray(f).resize(size), np.float32) for f in rec.frames]
            for t in range(frames):
                x = t / (frames - 1) * (len(keys) - 1)
                k, w = min(int(x), len(keys) - 2), x - min(int(x), len(keys) - 2)
                frame = ((1 - w) * keys[k] + w * keys[k + 1]).astype(np.uint8)
                dataset.add_frame({CAMERA: frame, "observation.state": np.array([t, e], np.float32)}, task=rec.task)
            dataset.save_episode()


def start_server(latency: float) -> tuple[subprocess.Popen, str]:
    process = subprocess.Popen([sys.executable, str(ROOT / "benchmarks" / "latency_server.py"), "--latency",
                                str(latency)], stdout=subprocess.PIPE, text=True)
    port = re.search(r":(\d+)", process.stdout.readline()).group(1)
    return process, f"http://127.0.0.1:{port}/v1"


def server_stats(base_url: str) -> dict:
    import httpx

    return httpx.get(base_url + "/stats", timeout=30).json()


def peak_tree_rss(process: subprocess.Popen) -> float:
    """Peak RSS in MB of `process` and its children together (its preparing processes), sampled until it exits."""
    import psutil

    root, peak = psutil.Process(process.pid), 0
    while process.poll() is None:
        try:
            peak = max(peak, sum(p.memory_info().rss for p in [root, *root.children(recursive=True)]))
        except psutil.Error:  # a child that exited between listing and reading
            pass
        time.sleep(0.05)
    return peak / 2**20


def gvl_score(source: Path, base_url: str, out: Path, concurrency: int, episodes: int, num_frames: int,
              image_size: int, *flags: str) -> dict:
    """`gvl score` in a fresh process: its wall, its scoring loop's wall and its peak RSS (with its children)."""
    command = [str(Path(sys.executable).with_name("gvl")), "score", str(source), "--backend", "openai",
               "--model", MODEL, "--base-url", base_url, "--no-cache", "--no-progress", "--num-frames",
               str(num_frames), "--image-size", str(image_size), "--concurrency", str(concurrency),
               "--episodes", f"0:{episodes}", "--output", str(out), *flags]
    start = time.perf_counter()
    process = subprocess.Popen(command, env=USER_ENV, stdout=subprocess.DEVNULL)
    rss = peak_tree_rss(process)
    wall = time.perf_counter() - start
    if process.returncode != 0:
        raise RuntimeError(f"gvl score exited {process.returncode}")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] == 0, summary
    return {"wall": wall, "loop": summary["wall_seconds"], "rss_mb": rss, "prepared_in": summary["prepared_in"]}


def _settings(num_frames: int, image_size: int):
    from gvl.settings import estimator_settings

    return estimator_settings("gvl", {"model": f"openai:{MODEL}", "base_url": "http://127.0.0.1:9/v1",
                                      "num_frames": num_frames, "image_size": image_size, "cache": False})


def preparation(source: Path, sample: list[int], cores: int, num_frames: int, image_size: int) -> dict:
    """CPU seconds per episode (serial), and the sample's wall one after another, by threads, by processes
    (`gvl.runs.processes`, what `--prepare-in processes` uses; its start-up not timed)."""
    from gvl.runs.processes import ProcessPreparer
    from gvl.runs.score import EpisodeWork
    from gvl.settings import RunSettings, estimator_for
    from gvl.sources.datasets import open_dataset

    settings = _settings(num_frames, image_size)
    factory = functools.partial(estimator_for, settings, RunSettings(), sending=False)
    dataset = open_dataset(source)
    work = EpisodeWork(dataset, factory(1.0))
    cpu, start = time.process_time(), time.perf_counter()
    for index in sample:
        work.prepare(index)
    serial, cpu = time.perf_counter() - start, time.process_time() - cpu
    start = time.perf_counter()
    with ThreadPoolExecutor(cores) as pool:
        list(pool.map(work.prepare, sample))
    threads = time.perf_counter() - start
    with ProcessPreparer(cores, dataset.open_args, factory, None, local=work.prepare) as prepare, \
            ThreadPoolExecutor(cores) as pool:
        list(pool.map(prepare, sample[:cores]))  # start-up and imports, not timed
        start = time.perf_counter()
        list(pool.map(prepare, sample))
        processes = time.perf_counter() - start
    return {"cpu_per_episode": cpu / len(sample), "serial": serial, "threads": threads, "processes": processes}


def request_bodies(source: Path, episodes: int, num_frames: int, image_size: int) -> list[dict]:
    """The requests `gvl score` sends, built beforehand (two threads) for the bare client."""
    from gvl.settings import RunSettings, estimator_for
    from gvl.sources.datasets import open_dataset

    dataset = open_dataset(source)
    estimator = estimator_for(_settings(num_frames, image_size), RunSettings(), 1.0, sending=False)
    backend = estimator.client.backend
    with ThreadPoolExecutor(2) as pool:
        return list(pool.map(lambda i: backend.request(estimator.prompts(dataset.episode(i))[0]), range(episodes)))


def bare_client(bodies: list[dict], base_url: str, concurrency: int) -> float:
    """Wall time of the prepared requests POSTed by a plain thread pool."""
    import httpx

    with httpx.Client(base_url=base_url, limits=httpx.Limits(max_connections=concurrency)) as client:
        def post(body: dict) -> None:
            client.post("/chat/completions", json=body, timeout=120).raise_for_status()

        post(bodies[0])  # warm the connection pool
        start = time.perf_counter()
        with ThreadPoolExecutor(concurrency) as pool:
            list(pool.map(post, bodies))
        return time.perf_counter() - start


def load() -> str:
    return "load average " + ", ".join(f"{x:.1f}" for x in os.getloadavg())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=250)
    parser.add_argument("--frames", type=int, default=60, help="frames per episode")
    parser.add_argument("--size", default="640x480", help="video WIDTHxHEIGHT")
    parser.add_argument("--num-frames", type=int, default=30, help="frames gvl sends per episode")
    parser.add_argument("--image-size", type=int, default=512, help="gvl score --image-size")
    parser.add_argument("--latency", type=float, default=0.4)
    parser.add_argument("--sample", type=int, default=0, help="episodes whose preparation is timed (0: all)")
    parser.add_argument("--data", type=Path, help="dataset folder (written if absent, reused if present)")
    args = parser.parse_args()
    if not DATA.exists():
        sys.exit(f"needs {SHARED} (the recorded robot frames)")
    size = tuple(int(x) for x in args.size.split("x"))
    cores = len(os.sched_getaffinity(0))
    shape = (args.num_frames, args.image_size)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        source = args.data or tmp / "lerobot_av1"
        if not (source / "meta" / "info.json").exists():
            start = time.perf_counter()
            write_dataset(source, args.episodes, args.frames, size)
            print(f"dataset: {args.episodes} x {args.frames} frames at {args.size}, written by LeRobot "
                  f"in {time.perf_counter() - start:.0f} s ({load()})", flush=True)
        info = json.loads((source / "meta" / "info.json").read_text())
        print(f"codec {info['features'][CAMERA]['info']['video.codec']}, LeRobot {info['codebase_version']}, "
              f"{info['total_episodes']} episodes of {info['total_frames'] // info['total_episodes']} frames at "
              f"{info['features'][CAMERA]['shape'][1]}x{info['features'][CAMERA]['shape'][0]}; gvl sends "
              f"{args.num_frames} frames at {args.image_size} px")
        prep_sample = list(range(min(args.sample or args.episodes, args.episodes)))
        prep = preparation(source, prep_sample, cores, *shape)
        print(f"preparation of {len(prep_sample)} episodes: {prep['cpu_per_episode'] * 1000:.0f} ms CPU each; "
              f"serial {prep['serial']:.2f} s, {cores} threads {prep['threads']:.2f} s "
              f"({prep['serial'] / prep['threads']:.2f}x), {cores} processes {prep['processes']:.2f} s "
              f"({prep['serial'] / prep['processes']:.2f}x) ({load()})", flush=True)
        bodies = request_bodies(source, args.episodes, *shape)
        small = max(1, args.episodes // 5)  # first: it also leaves the bytecode caches a user's install has
        server, base_url = start_server(args.latency)
        try:
            fifth = gvl_score(source, base_url, tmp / "small", 32, small, *shape, "--prepare-in", "processes")
        finally:
            server.kill()
        runs = {}
        bares: dict[int, tuple[float, dict]] = {}
        for concurrency, flags in ((16, ("--prepare-in", "threads")), (16, ("--prepare-in", "threads", FIXED)),
                                   (32, ("--prepare-in", "threads")), (32, ("--prepare-in", "threads", FIXED)),
                                   (32, ("--prepare-in", "processes"))):
            server, base_url = start_server(args.latency)
            try:
                run = gvl_score(source, base_url, tmp / f"run{concurrency}-{flags[-1]}", concurrency, args.episodes,
                                *shape, *flags)
                flight = server_stats(base_url)["in_flight"]
            finally:
                server.kill()
            if concurrency not in bares:  # one bare client per concurrency, its own server
                server, base_url = start_server(args.latency)
                try:
                    bares[concurrency] = bare_client(bodies, base_url, concurrency), server_stats(base_url)["in_flight"]
                finally:
                    server.kill()
            bare, bare_flight = bares[concurrency]
            network = args.latency * args.episodes / concurrency
            floor = max(network, prep["cpu_per_episode"] * args.episodes / cores)
            runs[concurrency, flags] = run
            limit = "fixed concurrency" if FIXED in flags else "adaptive limit (default)"
            print(f"C={concurrency} {limit}, prepared in {run['prepared_in']}: gvl score "
                  f"loop {run['loop']:.2f} s (process {run['wall']:.2f} s), floor {floor:.2f} s "
                  f"(network {network:.2f} s) -> {run['loop'] / floor:.3f}x the floor (target <= 1.15); "
                  f"{run['loop'] / bare:.3f}x the bare client {bare:.2f} s (target <= 1.1); in flight mean "
                  f"{flight['mean']:.1f} p10 {flight['p10']:.0f} (bare client {bare_flight['mean']:.1f} / "
                  f"{bare_flight['p10']:.0f}); peak RSS with its children {run['rss_mb']:.0f} MB ({load()})",
                  flush=True)
        whole = runs[32, ("--prepare-in", "processes")]["rss_mb"]
        print(f"peak RSS at C=32: {whole:.0f} MB for {args.episodes} episodes, {fifth['rss_mb']:.0f} "
              f"MB for {small}: ratio {whole / fifth['rss_mb']:.2f} ({load()})")


if __name__ == "__main__":
    main()
