"""95% intervals for success rates: over training seeds, and over pooled rollouts."""
from __future__ import annotations

import math
from typing import Sequence


def seed_interval(rates: Sequence[float], level: float = 0.95) -> tuple[float, float, float]:
    """Mean of per-seed success rates with a Student-t interval over seeds (training variance included).

    One seed has no spread to measure: its interval is the whole [0, 1].
    """
    from scipy import stats  # here, not at the top: every `gvl` command's parser imports this module's package

    n = len(rates)
    mean = sum(rates) / n
    if n < 2:
        return mean, 0.0, 1.0
    sd = math.sqrt(sum((r - mean) ** 2 for r in rates) / (n - 1))
    half = float(stats.t.ppf(0.5 + level / 2, n - 1)) * sd / math.sqrt(n)
    return mean, max(0.0, mean - half), min(1.0, mean + half)


def wilson_interval(successes: int, trials: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (rollout-to-rollout variation only)."""
    from scipy import stats

    if trials == 0:
        return 0.0, 1.0
    z = float(stats.norm.ppf(0.5 + level / 2))
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return max(0.0, centre - half), min(1.0, centre + half)
