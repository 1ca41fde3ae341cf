"""Alarm statistics: causal functions of a rollout's per-step scores (in the units its thresholds
are calibrated in), whose episode maximum is what a conformal threshold is calibrated on and what
an alarm compares with it.

The split-conformal guarantee (`monitor.calibration`) holds for the episode maximum of any causal
statistic that is fixed before calibration: a new success's maximum is then exchangeable with the
calibration successes' maxima, so it exceeds their ceil((N+1)(1-alpha))-th smallest with
probability at most alpha, whatever the statistic. A statistic that accumulates evidence (a short
running mean, a CUSUM) can cross sooner than the score itself when a failure raises the score
steadily but modestly, at the same guarantee.

    score   the step's score itself (the paper's rule)
    mean3   the mean of the last 3 steps' scores
    cusum   S_t = max(0, S_{t-1} + x_t - CUSUM_DRIFT): what the scores exceed the drift by, summed
            since they last stayed below it (its drift is in units of one camera view's
            progress-normalised score, so it needs those: `needs_normalised`)

Each is an `Accumulator` that takes one step's score at a time (`push`) and says beforehand which
score this step would cross a threshold at (`limit`), so that an online monitor shows the score
against a moving limit and alarms exactly where the statistic crosses; `alarm_series` runs one
over a whole series `(T,)` (NaN before the first full window) to `(T,)` (`Accumulator.series`),
NaN where no score has been seen yet.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections import deque

import numpy as np

from monitor.calibration import JOINT_VIEW
from registry import Registry

MEAN_WINDOW = 3
CUSUM_DRIFT = 1.0
"""The CUSUM's drift, in units of the progress-normalised score (1: the nominal steps' 90th
percentile at that progress, `monitor.normalise.SCALE_QUANTILE`)."""
DEFAULT_STATISTIC = "score"


class Accumulator(ABC):
    """A statistic's state over one episode's scores, pushed one step at a time."""

    needs_normalised = False
    """Whether the statistic has a scale of its own, that of one camera view's
    progress-normalised score (`monitor.normalise`), so that raw scores (the episode threshold)
    and the joint view's (tail surprises) make no sense to it."""

    @abstractmethod
    def push(self, value: float) -> float:
        """The statistic after this step's score `value` (NaN: no score yet; the state is kept);
        NaN while no score has been seen."""

    @abstractmethod
    def limit(self, threshold: float) -> float:
        """The least score this step crosses `threshold` above (the statistic after pushing it
        exceeds `threshold` iff the score exceeds this)."""

    def series(self, scores: np.ndarray) -> np.ndarray:
        """`(T,)` the statistic after each score of `scores` `(T,)`, pushed in turn."""
        return np.array([self.push(float(x)) for x in np.asarray(scores, dtype=float)])


STATISTICS: Registry[type[Accumulator]] = Registry("alarm statistic")
"""The alarm statistics by name (`score` is the paper's rule)."""


@STATISTICS.register("score")
class Score(Accumulator):
    """The score itself."""

    def push(self, value: float) -> float:
        return float(value)

    def limit(self, threshold: float) -> float:
        return threshold

    def series(self, scores: np.ndarray) -> np.ndarray:
        return np.asarray(scores, dtype=float).copy()


@STATISTICS.register(f"mean{MEAN_WINDOW}")
class RunningMean(Accumulator):
    """The mean of the last `window` scores seen (of fewer before `window` have been)."""

    def __init__(self, window: int = MEAN_WINDOW) -> None:
        self.recent: deque[float] = deque(maxlen=window)

    def push(self, value: float) -> float:
        if np.isfinite(value):
            self.recent.append(float(value))
        return sum(self.recent) / len(self.recent) if self.recent else float("nan")

    def limit(self, threshold: float) -> float:
        kept = list(self.recent)
        if len(kept) == self.recent.maxlen:
            kept = kept[1:]  # the oldest leaves as this step's score comes in
        return (len(kept) + 1) * threshold - sum(kept)


@STATISTICS.register("cusum")
class Cusum(Accumulator):
    """Page's CUSUM of the scores above `drift`; a step without a score leaves it as it was."""

    needs_normalised = True

    def __init__(self, drift: float = CUSUM_DRIFT) -> None:
        self.drift, self.level, self.started = drift, 0.0, False

    def push(self, value: float) -> float:
        if np.isfinite(value):
            self.level, self.started = max(0.0, self.level + value - self.drift), True
        return self.level if self.started else float("nan")

    def limit(self, threshold: float) -> float:
        return threshold + self.drift - self.level


def accumulator(name: str) -> Accumulator:
    """A fresh state of the statistic `name` (`STATISTICS`)."""
    return STATISTICS.get(name)()


def alarm_series(name: str, scores: np.ndarray) -> np.ndarray:
    """The statistic `name` (`STATISTICS`) of a score series `(T,)`."""
    return accumulator(name).series(scores)


def applies(name: str, kind: str, view: str) -> bool:
    """Whether the statistic `name` applies to the scores of `view` under a `kind` threshold: one
    with a scale of its own (`needs_normalised`) to one camera view's progress-normalised scores
    only."""
    normalised = kind == "progress" and view != JOINT_VIEW
    return normalised or not STATISTICS.get(name).needs_normalised


def check_statistic(name: str, kind: str, view: str) -> None:
    """Refuse the statistic `name` on the scores of `view` under a `kind` threshold where it does
    not apply (`applies`)."""
    if not applies(name, kind, view):
        raise ValueError(
            f"the alarm statistic {name} needs one camera view's progress-normalised scores: "
            "use it with --threshold progress and --view wrist or fixed"
        )
