"""Alarm statistics: causal functions of a rollout's per-step (normalised) scores, whose episode
maximum is what a conformal threshold is calibrated on and what an alarm compares with it.

The split-conformal guarantee (`monitor.calibration`) holds for the episode maximum of any causal
statistic that is fixed before calibration: a new success's maximum is then exchangeable with the
calibration successes' maxima, so it exceeds their ceil((N+1)(1-alpha))-th smallest with
probability at most alpha, whatever the statistic. A statistic that accumulates evidence (a short
running mean, a CUSUM) can cross sooner than the score itself when a failure raises the score
steadily but modestly, at the same guarantee.

    score   the step's score itself (the paper's rule)
    mean3   the mean of the last 3 steps' scores
    cusum   S_t = max(0, S_{t-1} + x_t - CUSUM_DRIFT): what the scores exceed the drift by, summed
            since they last stayed below it

Each maps a score series `(T,)` (NaN before the first full window) to a series `(T,)`, NaN where
no score has been seen yet; step t's value uses steps <= t only.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np

from registry import Registry

Statistic = Callable[[np.ndarray], np.ndarray]

STATISTICS: Registry[Statistic] = Registry("alarm statistic")
"""The alarm statistics by name (`score` is the paper's rule)."""

MEAN_WINDOW = 3
CUSUM_DRIFT = 1.0
"""The CUSUM's drift, in units of the progress-normalised score (1: the nominal steps' 90th
percentile at that progress, `monitor.normalise.SCALE_QUANTILE`)."""


@STATISTICS.register("score")
def score(scores: np.ndarray) -> np.ndarray:
    """The score itself."""
    return np.asarray(scores, dtype=float).copy()


@STATISTICS.register(f"mean{MEAN_WINDOW}")
def running_mean(scores: np.ndarray, window: int = MEAN_WINDOW) -> np.ndarray:
    """The mean of the last `window` scores seen (of fewer before `window` have been)."""
    out = np.full(np.shape(scores), np.nan)
    recent: deque[float] = deque(maxlen=window)
    for t, value in enumerate(np.asarray(scores, dtype=float)):
        if np.isfinite(value):
            recent.append(float(value))
        if recent:
            out[t] = sum(recent) / len(recent)
    return out


@STATISTICS.register("cusum")
def cusum(scores: np.ndarray, drift: float = CUSUM_DRIFT) -> np.ndarray:
    """Page's CUSUM of the scores above `drift`; a step without a score leaves it as it was."""
    x = np.asarray(scores, dtype=float)
    out = np.full(x.shape, np.nan)
    level, started = 0.0, False
    for t, value in enumerate(x):
        if np.isfinite(value):
            level, started = max(0.0, level + value - drift), True
        if started:
            out[t] = level
    return out


def alarm_series(name: str, scores: np.ndarray) -> np.ndarray:
    """The statistic `name` (`STATISTICS`) of a score series `(T,)`."""
    return STATISTICS.get(name)(scores)
