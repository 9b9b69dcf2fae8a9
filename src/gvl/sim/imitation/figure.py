"""The paper's "success-filtered imitation" figure: policy success rate vs VOC threshold.

VOC-filtered selections are a line over the thresholds (95% intervals over seeds as
error bars); all data, the oracle filter, AWR and RA-BC are horizontal references with their
intervals as bands, so one glance shows whether filtering by the estimator's values
moves a policy from the all-data level towards the oracle's.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from matplotlib.figure import Figure

REFERENCE_STYLE = {"all": ("tab:gray", "all data"), "oracle": ("tab:green", "oracle (simulator labels)"),
                   "awr": ("tab:purple", "AWR"), "rabc": ("tab:orange", "RA-BC (LeRobot's weights)")}


def plot_success_vs_threshold(summary: Sequence[dict[str, Any]], path: str | Path | None = None) -> Path | None:
    """Draw the figure from `summarize`'s rows; returns the written path (None without a path)."""
    rows = [r for r in summary if r.get("success_rate") is not None]
    figure = Figure(figsize=(5.5, 3.6), dpi=120)
    ax = figure.add_subplot()
    filtered = sorted((r for r in rows if r["method"] == "voc"), key=lambda r: r["threshold"])
    if filtered:
        x = [r["threshold"] for r in filtered]
        y = [r["success_rate"] for r in filtered]
        err = [[m - r["ci_low"] for m, r in zip(y, filtered)], [r["ci_high"] - m for m, r in zip(y, filtered)]]
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, color="tab:blue", label="VOC-filtered")
    for r in rows:
        if r["method"] in REFERENCE_STYLE:
            color, label = REFERENCE_STYLE[r["method"]]
            ax.axhline(r["success_rate"], color=color, linestyle="--", label=label)
            ax.axhspan(r["ci_low"], r["ci_high"], color=color, alpha=0.12)
    ax.set_xlabel("VOC threshold (episodes kept: VOC > threshold)")
    ax.set_ylabel("policy success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=7, loc="best")
    figure.tight_layout()
    if path is None:
        return None
    figure.savefig(path)
    return Path(path)
