"""`gvl score`: every episode of a dataset scored into a run directory, resumably."""
from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path
from typing import Any

from gvl.cli._options import add_estimator_arguments, build_estimator

HELP = "score every episode of a dataset (LeRobot, HDF5, RLDS, manifest) into a run directory"

# Settings that change the answers: a run directory resumed with other values is refused.
IDENTITY = ("source", "estimator", "model", "backend", "num_frames", "seed", "no_shuffle", "permutations",
            "template", "image_size", "camera", "camera_layout", "task")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", metavar="SOURCE",
                        help="LeRobot dataset folder or hub repo id, .hdf5 file(s), RLDS builder folder, or manifest .csv/.jsonl")
    parser.add_argument("--output", "-o", type=Path, required=True, metavar="RUN_DIR",
                        help="run directory (created; an existing one is resumed)")
    parser.add_argument("--episodes", help="episode selection: 0:100, 3,7,9 or 0:10,50:60 (default: all)")
    parser.add_argument("--camera", action="append", metavar="KEY",
                        help="camera key (repeat for several, tiled into one image per time step)")
    parser.add_argument("--camera-layout", choices=("row", "grid", "sequence"), default="row",
                        help="several cameras: tiled in a row or grid, or (GVL) shown one after another per frame")
    parser.add_argument("--task", help="task text for episodes whose source has none")
    run = parser.add_argument_group("throughput")
    run.add_argument("--concurrency", type=int, default=32, help="episodes in flight at once (default 32)")
    run.add_argument("--rpm", type=float, help="client-side limit: requests per minute")
    run.add_argument("--tpm", type=float, help="client-side limit: tokens per minute")
    run.add_argument("--executor", choices=("local", "ray"), default="local", help="threads here, or a Ray cluster")
    run.add_argument("--ray-address", help="Ray cluster address (default: start a local Ray)")
    run.add_argument("--ray-workers", type=int, help="Ray actors (default: the cluster's CPUs)")
    run.add_argument("--retry-failed", action="store_true",
                     help="when resuming, also redo episodes that ended in an error (not refusals or bad answers)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--dry-run", action="store_true", help="estimate tokens and cost; send nothing")
    add_estimator_arguments(parser)


def settings(args: argparse.Namespace) -> dict[str, Any]:
    """The command's settings as plain JSON (config.json); holds no secret (keys come from the environment)."""
    values = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if not k.startswith("_")}
    values.pop("command", None)
    return values


def make_estimator(config: dict[str, Any], share: float):
    """The estimator the settings name, behind a client with the run's share of the rate limits.

    Module-level and fed plain settings so a Ray worker can build its own.
    """
    from gvl.ratelimit import RateLimiter

    args = argparse.Namespace(**config)
    # Always a limiter, even unlimited: it is what turns one thread's 429 into everyone's slow-down.
    limiter = RateLimiter(args.rpm * share if args.rpm else None, args.tpm * share if args.tpm else None)
    return build_estimator(args, limiter=limiter)


def run(args: argparse.Namespace) -> int:
    from gvl.runs.score import score_dataset
    from gvl.runs.store import RunStore
    from gvl.sources.datasets import open_dataset

    dataset = open_dataset(args.source, episodes=args.episodes, cameras=args.camera,
                           camera_layout=args.camera_layout, task=args.task)
    config = settings(args)
    if args.dry_run:
        return _dry_run(config, dataset)
    store = RunStore(args.output, config, identity=IDENTITY)
    done = store.finished - store.errors if args.retry_failed else store.finished
    todo = len([i for i in dataset.indices if i not in done])
    progress = _Progress(len(dataset), len(dataset) - todo, disable=args.no_progress)
    try:
        with progress:
            summary = score_dataset(dataset, functools.partial(make_estimator, config), store,
                                    concurrency=args.concurrency, executor=args.executor,
                                    ray_address=args.ray_address, ray_workers=args.ray_workers, on_row=progress.update,
                                    retry_failed=args.retry_failed)
    finally:
        store.close()
    voc = summary["mean_voc"]
    print(f"{summary['episodes']} episodes in {args.output}: {summary['failed']} failed, "
          f"mean VOC {'n/a' if voc is None else f'{voc:.3f}'}, "
          f"{summary['input_tokens'] + summary['output_tokens']} tokens"
          + (f", ${summary['cost']:.4f}" if summary.get("cost") is not None else ""))
    return 0


def _dry_run(config: dict[str, Any], dataset) -> int:
    try:
        from gvl.dryrun import estimate
    except ImportError:
        print(f"{len(dataset)} episodes would be scored (no cost estimator available)")
        return 0
    print(estimate(make_estimator(config, 1.0), iter(dataset)))  # streamed, like the run itself
    return 0


class _Progress:
    """A rich progress bar: done, failed, ETA, tokens, cost."""

    def __init__(self, total: int, done: int, disable: bool):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.failed = 0
        self.tokens = 0
        self.cost = 0.0
        self.progress = Progress(
            TextColumn("scoring"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
            TextColumn("{task.fields[stats]}"), disable=disable or not sys.stderr.isatty(),
            console=None, transient=False,
        )
        self.task = self.progress.add_task("score", total=total, completed=done, stats="")

    def __enter__(self):
        self.progress.__enter__()
        return self

    def __exit__(self, *exc):
        return self.progress.__exit__(*exc)

    def update(self, row: dict[str, Any]) -> None:
        from gvl.types import FAILED_STATUSES

        self.failed += row["status"] in FAILED_STATUSES
        self.tokens += (row.get("input_tokens") or 0) + (row.get("output_tokens") or 0)
        self.cost += row.get("cost") or 0.0
        self.progress.update(self.task, advance=1,
                             stats=f"failed {self.failed}  tokens {self.tokens:,}  ${self.cost:.4f}")
