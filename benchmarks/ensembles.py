"""Ensembles of shuffled queries: does VOC variance across seeds fall with M permutations?

A real VLM answers differently for each frame order. `replay_vlm.py --noise 10` simulates
that around the recorded Gemini values: the same request gets the same answer, another
frame order another draw (standard deviation 10 percentage points). For every recorded
trajectory of ../shared/data/gvl_site, and M = 1, 3, 5 permutations per trajectory, this
script scores the trajectory with 10 estimator seeds and prints the VOC's standard
deviation across seeds and its mean, against the VOC of the noise-free recorded values.
The per-frame median over M answers should pull VOC toward the recorded one and make it
less seed-dependent.

Identical requests are answered once (a throw-away response cache): the M=3 ensemble of
seed s contains the M=1 query of seed s, so 12 trajectories x 10 seeds x 5 permutations
= 600 requests in all.

    .venv/bin/python benchmarks/ensembles.py [--seeds 10] [--noise 10] [--workers 4]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.gvl_site import load_recorded, recorded_files  # noqa: E402
from tests.replay import DATA, SHARED, TOOL, start_replay  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--noise", type=float, default=10.0)
    parser.add_argument("--permutations", type=int, nargs="+", default=[1, 3, 5])
    parser.add_argument("--workers", type=int, default=4, help="trajectories scored at once")
    args = parser.parse_args()
    if not TOOL.exists():
        raise SystemExit(f"{SHARED} is absent: this benchmark needs the replay server and the recorded data")

    os.environ["GVL_CACHE_DIR"] = tempfile.mkdtemp(prefix="gvl-ensembles-")  # never the user's cache
    from gvl.backends.openai import OpenAIBackend
    from gvl.estimators.gvl import GVL
    from gvl.sources import load_trajectory

    recordings = [load_recorded(p) for p in recorded_files(DATA)]
    trajectories = [load_trajectory(np.stack(r.frames), task=r.task, id=r.name) for r in recordings]
    server = start_replay("--noise", str(args.noise))
    started = time.perf_counter()
    try:
        backend = OpenAIBackend("replay-gemini", base_url=server.base_url, api_key="unused")

        def score(job: tuple[int, int, int]) -> tuple[int, int, int, float | None]:
            t, m, seed = job
            estimator = GVL(backend, num_frames=len(trajectories[t]), seed=seed, permutations=m)
            return t, m, seed, estimator.predict(trajectories[t]).voc

        jobs = [(t, m, s) for m in args.permutations for t in range(len(trajectories)) for s in range(args.seeds)]
        with ThreadPoolExecutor(args.workers) as pool:
            results = list(pool.map(score, jobs))
    finally:
        server.stop()
    elapsed = time.perf_counter() - started

    vocs = {(t, m): [] for t in range(len(trajectories)) for m in args.permutations}
    for t, m, _, value in results:
        vocs[t, m].append(np.nan if value is None else value)
    recorded = np.array([r.voc for r in recordings])
    print(f"replay --noise {args.noise:g}, {len(recordings)} trajectories x {args.seeds} seeds, "
          f"{len(jobs)} predictions in {elapsed:.0f} s\n")
    header = f"{'trajectory':<58} {'recorded':>8}" + "".join(f"   M={m}: mean   sd" for m in args.permutations)
    print(header)
    for t, r in enumerate(recordings):
        cells = "".join(f"   {np.nanmean(vocs[t, m]):>10.3f} {np.nanstd(vocs[t, m], ddof=1):>5.3f}"
                        for m in args.permutations)
        print(f"{r.name[:58]:<58} {recorded[t]:>8.3f}{cells}")
    print()
    print(f"{'M':>3} {'mean sd across seeds':>21} {'mean VOC':>9} {'|mean VOC - recorded|':>22} "
          f"{'mean |VOC - recorded|':>22} {'failed':>7}")
    baseline = None
    for m in args.permutations:
        table = np.array([vocs[t, m] for t in range(len(trajectories))])
        sd = np.nanmean(np.nanstd(table, axis=1, ddof=1))
        bias = np.nanmean(np.abs(np.nanmean(table, axis=1) - recorded))  # of the seed-average
        error = np.nanmean(np.abs(table - recorded[:, None]))  # of one run, what a user gets
        baseline = baseline or sd
        print(f"{m:>3} {sd:>21.4f} {np.nanmean(table):>9.3f} {bias:>22.4f} {error:>22.4f} "
              f"{int(np.isnan(table).sum()):>7}"
              f"   (sd ratio to M={args.permutations[0]}: {sd / baseline:.2f})")
    print(f"\nrecorded (noise-free) mean VOC: {recorded.mean():.3f}")


if __name__ == "__main__":
    main()
