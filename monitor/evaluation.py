"""Statistics of a detection study beyond detected/total: a threshold-free ranking of the
episode-peak scores (AUROC) and a confidence bound on an observed false-alarm rate."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def auroc(
    negatives: Sequence[float] | np.ndarray, positives: Sequence[float] | np.ndarray
) -> float:
    """Area under the ROC curve of a score separating `positives` (peaks of failed rollouts)
    from `negatives` (peaks of successes): the probability that a positive outscores a
    negative, ties counting half. 1 separates perfectly, 0.5 is chance."""
    neg = np.asarray(negatives, dtype=float).ravel()
    pos = np.asarray(positives, dtype=float).ravel()
    if len(neg) == 0 or len(pos) == 0:
        raise ValueError(f"AUROC needs both kinds of episode (have {len(neg)} and {len(pos)})")
    above = (pos[:, None] > neg[None, :]).mean()
    ties = (pos[:, None] == neg[None, :]).mean()
    return float(above + 0.5 * ties)


def rate_upper_bound(events: int, trials: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson upper bound on a rate seen as `events` in `trials`: the rate p
    at which `events` or fewer would be seen with probability 1 - confidence."""
    if trials < 1 or not 0 <= events <= trials:
        raise ValueError(f"need 0 <= events <= trials and trials >= 1, got {events} of {trials}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if events == trials:
        return 1.0

    def at_most_events(p: float) -> float:
        return sum(
            math.comb(trials, i) * p**i * (1.0 - p) ** (trials - i) for i in range(events + 1)
        )

    low, high = events / trials, 1.0  # at_most_events falls from >= 1/2 to 0 on this interval
    for _ in range(60):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if at_most_events(mid) > 1.0 - confidence else (low, mid)
    return 0.5 * (low + high)
