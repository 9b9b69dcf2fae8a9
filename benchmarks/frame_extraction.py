"""Benchmark: 30 frames out of a 70 s, 30 fps, 848x360 H.264 video.

Run: .venv/bin/python benchmarks/frame_extraction.py [--seconds 70] [--repeats 3]

Encodes (in a temp dir, with PyAV, preset ultrafast) the same content twice: a keyframe
every 2 frames (how LeRobot encodes) and one every 250 frames, ~8 s (like the ALOHA clips
in ../shared, whose frames are looped for realistic content when present). Then times
extracting 30 evenly spaced frames with gvl's reader against (i) decoding and converting
every frame to an array (what peers do) and (ii) one sequential decode converting only
the 30 frames, and measures the reader's peak memory on a 20 s and the 70 s video, each
in a fresh process. Prints ratios measured in this one run; targets: >= 10x faster than
(i) with dense keyframes; with sparse ones within 1.3x of (ii) and >= 2x faster than (i);
peak memory independent of video length.
"""
from __future__ import annotations

import argparse
import itertools
import resource
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from fractions import Fraction
from multiprocessing import get_context
from pathlib import Path
from typing import Callable, Iterator

import av
import numpy as np

from gvl.sources.video import VideoFrames

ALOHA = Path(__file__).resolve().parents[2] / "shared" / "data" / "aloha"
WIDTH, HEIGHT, FPS, NUM_FRAMES = 848, 360, 30, 30
KEYFRAME_INTERVALS = {"dense": 2, "sparse": 250}


# --------------------------------------------------------------------------- test videos


def content_frames() -> Iterator[av.VideoFrame]:
    """Real ALOHA frames, looped, when ../shared is here; moving synthetic content otherwise."""
    clips = sorted(ALOHA.glob("*/*.mp4"))
    if clips:
        for clip in itertools.cycle(clips):
            with av.open(str(clip)) as container:
                for frame in container.decode(video=0):
                    if (frame.width, frame.height) == (WIDTH, HEIGHT):
                        yield frame
    else:
        x = np.arange(WIDTH)[None, :, None]
        y = np.arange(HEIGHT)[:, None, None]
        for t in itertools.count():
            image = ((x + 3 * t) % 256 ^ (y + t) % 256) * np.array([1, 0.5, 0.25])
            yield av.VideoFrame.from_ndarray(image.astype(np.uint8), format="rgb24")


def encode_videos(folder: Path, seconds: dict[str, int]) -> dict[tuple[str, str], Path]:
    """One pass over the content, encoding every (keyframe density, length) variant at once."""
    outputs, streams = {}, {}
    for (density, gop), (label, length) in itertools.product(KEYFRAME_INTERVALS.items(), seconds.items()):
        path = folder / f"{density}_{label}.mp4"
        container = av.open(str(path), "w")
        stream = container.add_stream("libx264", rate=FPS)
        stream.width, stream.height, stream.pix_fmt = WIDTH, HEIGHT, "yuv420p"
        stream.codec_context.gop_size = gop
        stream.options = {"preset": "ultrafast"}
        outputs[density, label] = path
        streams[density, label] = (container, stream, length * FPS)
    total = max(n for _, _, n in streams.values())
    for i, frame in enumerate(itertools.islice(content_frames(), total)):
        frame = frame.reformat(format="yuv420p")
        frame.pts, frame.time_base = i, Fraction(1, FPS)
        for container, stream, n in streams.values():
            if i < n:
                container.mux(stream.encode(frame))
    for container, stream, _ in streams.values():
        container.mux(stream.encode(None))
        container.close()
    return outputs


# --------------------------------------------------------------------------- the three readers


def evenly_spaced(count: int) -> list[int]:
    return sorted({int(round(i)) for i in np.linspace(0, count - 1, NUM_FRAMES)})


def sequential_decode(path: Path, wanted: list[int], convert_all: bool, frame_threads: bool) -> list[np.ndarray]:
    """One decode pass from the start.

    With `convert_all` every frame becomes an array, as peers write it (`for frame in
    container.decode(video=0): frame.to_ndarray()`, PyAV's default threading); only the
    wanted arrays are kept, so the baseline is not also charged for holding the whole video
    in memory. Without it only the wanted frames are converted.
    """
    keep, last, frames = set(wanted), wanted[-1], []
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        if frame_threads:
            stream.thread_type = "AUTO"
        for i, frame in enumerate(container.decode(stream)):
            if convert_all or i in keep:
                array = frame.to_ndarray(format="rgb24")
                if i in keep:
                    frames.append(array)
            if i >= last and not convert_all:
                break
    return frames


def gvl_reader(path: Path, wanted: list[int], seek_cost: float | None = None) -> list[np.ndarray]:
    """gvl's reader from scratch: the packet index is built inside the timing."""
    video = VideoFrames(path) if seek_cost is None else VideoFrames(path, seek_cost=seek_cost)
    return video.read(wanted)


def fastest_times(readers: dict[str, Callable[[], list[np.ndarray]]], repeats: int) -> tuple[dict[str, float], dict]:
    """Fastest of `repeats` runs of each reader, and each reader's frames.

    The readers take turns, round after round, so a burst of load on this shared machine
    hits all of them alike instead of skewing one; the minimum is the least noisy figure.
    """
    times: dict[str, list[float]] = {name: [] for name in readers}
    frames = {}
    for _ in range(repeats):
        for name, read in readers.items():
            start = time.perf_counter()
            frames[name] = read()
            times[name].append(time.perf_counter() - start)
    return {name: min(values) for name, values in times.items()}, frames


# --------------------------------------------------------------------------- memory


def reader_peak_memory(path: Path) -> tuple[float, float]:
    """(peak RSS MB, peak RSS growth MB during the read) of gvl's reader, in a fresh process.

    RSS, not tracemalloc: decoded frames live in FFmpeg's buffers, which Python's
    allocator tracing never sees. The kernel's high-water mark is reset first (where
    Linux allows it), so the import's own peak does not hide the read's.
    """
    video = VideoFrames(path)
    wanted = evenly_spaced(len(video))
    before = _rss_mb("VmRSS")
    _reset_peak_rss()
    frames = video.read(wanted)
    peak = _rss_mb("VmHWM")
    assert len(frames) == len(wanted)
    return peak, peak - before


def _rss_mb(field: str) -> float:
    status = Path("/proc/self/status")
    if status.exists():
        for line in status.read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _reset_peak_rss() -> None:
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def in_fresh_process(function, *args):
    with ProcessPoolExecutor(1, mp_context=get_context("spawn")) as pool:
        return pool.submit(function, *args).result()


# --------------------------------------------------------------------------- main


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=int, default=70, help="length of the long video")
    parser.add_argument("--short-seconds", type=int, default=20, help="length of the short video (memory check)")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per reader (the fastest counts)")
    args = parser.parse_args()
    content = "looped ALOHA frames" if ALOHA.exists() else "synthetic moving content"
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        videos = encode_videos(Path(tmp), {"long": args.seconds, "short": args.short_seconds})
        print(f"encoded 4 videos ({content}, {WIDTH}x{HEIGHT}, {FPS} fps) in {time.perf_counter() - start:.1f} s")
        ok = True
        for density in KEYFRAME_INTERVALS:
            ok &= report(density, videos[density, "long"], videos[density, "short"], args)
    print("all targets met" if ok else "SOME TARGETS MISSED")
    return 0 if ok else 1


def report(density: str, long_video: Path, short_video: Path, args) -> bool:
    total = len(VideoFrames(long_video))
    wanted = evenly_spaced(total)
    times, frames = fastest_times(
        {
            "gvl": lambda: gvl_reader(long_video, wanted),
            "all": lambda: sequential_decode(long_video, wanted, True, frame_threads=False),
            "all-threaded": lambda: sequential_decode(long_video, wanted, True, frame_threads=True),
            "only": lambda: sequential_decode(long_video, wanted, False, frame_threads=True),
            "seek-always": lambda: gvl_reader(long_video, wanted, seek_cost=0),
            "one-pass": lambda: gvl_reader(long_video, wanted, seek_cost=float("inf")),
        },
        args.repeats,
    )
    ours, every, every_threaded, only = times["gvl"], times["all"], times["all-threaded"], times["only"]
    seeking, one_pass = times["seek-always"], times["one-pass"]
    same = len(frames["gvl"]) == len(frames["all"]) and all(map(np.array_equal, frames["gvl"], frames["all"]))
    short_rss, short_growth = in_fresh_process(reader_peak_memory, short_video)
    long_rss, long_growth = in_fresh_process(reader_peak_memory, long_video)
    gop = KEYFRAME_INTERVALS[density]
    print(f"\n{density} keyframes (every {gop} frames), {len(wanted)} of {total} frames:")
    print(f"  gvl reader                       {ours:7.3f} s   (forced seek-every-frame {seeking:.3f} s, forced one pass {one_pass:.3f} s)")
    print(
        f"  (i) decode + convert every frame {every:7.3f} s   -> gvl is {every / ours:5.1f}x faster"
        f"   (with frame threading {every_threaded:.3f} s: {every_threaded / ours:.1f}x)"
    )
    print(f"  (ii) one pass, convert only {len(wanted)}   {only:7.3f} s   -> gvl takes {ours / only:5.2f}x its time")
    print(f"  frames identical to a full decode: {same}")
    print(
        f"  peak RSS {args.short_seconds} s video {short_rss:.0f} MB vs {args.seconds} s video {long_rss:.0f} MB"
        f" (ratio {long_rss / short_rss:.2f}); growth during the read {short_growth:.0f} MB vs {long_growth:.0f} MB"
        f" (ratio {long_growth / short_growth:.2f})"
    )
    memory_ok = long_growth / short_growth <= 1.2
    if density == "dense":
        return same and memory_ok and every / ours >= 10
    return same and memory_ok and ours / only <= 1.3 and every / ours >= 2


if __name__ == "__main__":
    sys.exit(main())
