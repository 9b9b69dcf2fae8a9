"""`gvl rank`: datasets ranked by mean VOC with bootstrap intervals, as table, CSV, Markdown, plot."""
from __future__ import annotations

import argparse
from pathlib import Path

HELP = "rank datasets by mean VOC with a bootstrap interval over one or more run directories"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN_DIR", help="run directories written by `gvl score`")
    parser.add_argument("--by", choices=("dataset", "run"), default="dataset",
                        help="group episodes by their dataset field (default; a row without one belongs to its "
                             "run directory) or by run directory (to compare models on the same data)")
    parser.add_argument("--failures-as-minus-one", action="store_true",
                        help="count failed predictions as VOC -1 (the paper's convention) instead of leaving them out")
    parser.add_argument("--confidence", type=float, default=0.95, help="interval level (default 0.95)")
    parser.add_argument("--resamples", type=int, default=10_000, help="bootstrap resamples (default 10000)")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    parser.add_argument("--csv", type=Path, metavar="FILE", help="write the table as CSV")
    parser.add_argument("--markdown", type=Path, metavar="FILE", help="write the table as Markdown")
    parser.add_argument("--plot", type=Path, metavar="FILE.png", help="bar plot of the ranking with intervals")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from gvl.apps.rank import rank_datasets, to_csv, to_markdown, to_rich_table
    from gvl.apps.rundir import load_runs

    ranks = rank_datasets(load_runs(args.runs), by=args.by,
                          failures_as=-1.0 if args.failures_as_minus_one else None,
                          confidence=args.confidence, resamples=args.resamples, seed=args.seed)
    convention = "failures counted as -1" if args.failures_as_minus_one else "failures left out"
    Console().print(to_rich_table(ranks, title=f"mean VOC by {args.by} ({convention})"))
    for path, text in ((args.csv, to_csv), (args.markdown, to_markdown)):
        if path:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text(ranks))
    if args.plot:
        from gvl.plots import plot_ranking

        args.plot.parent.mkdir(parents=True, exist_ok=True)
        plot_ranking([r.dataset for r in ranks], [r.mean_voc for r in ranks], [r.ci_low for r in ranks],
                     [r.ci_high for r in ranks], args.plot,
                     title=f"mean VOC by {args.by}, {args.confidence:.0%} bootstrap interval ({convention})")
    return 0
