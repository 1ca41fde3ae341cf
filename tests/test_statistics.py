"""The alarm statistics (`monitor.statistics`): causal, and under the split-conformal threshold of
their episode maxima a new success alarms with probability at most alpha, for every statistic, on
synthetic exchangeable episodes over many splits."""

from __future__ import annotations

import numpy as np
import pytest

from monitor.calibration import conformal_threshold
from monitor.statistics import (
    STATISTICS,
    Cusum,
    RunningMean,
    accumulator,
    alarm_series,
    check_statistic,
)

NAMES = [name for name, _ in STATISTICS.items()]


def _episode(rng: np.random.Generator) -> np.ndarray:
    """A success's normalised scores: NaN for the first window, then an AR(1) around 0.6 (steps
    correlated, as a world model's windows are), of a random length."""
    steps = int(rng.integers(60, 120))
    x = np.empty(steps)
    x[0] = 0.6
    for t in range(1, steps):
        x[t] = 0.6 + 0.7 * (x[t - 1] - 0.6) + rng.normal(0.0, 0.15)
    x[:4] = np.nan
    return np.abs(x)


@pytest.mark.parametrize("name", NAMES)
def test_the_false_alarm_rate_over_splits_is_at_most_alpha(name: str) -> None:
    rng = np.random.default_rng(0)
    alpha, calibration, splits = 0.1, 19, 400
    peaks = np.array([np.nanmax(alarm_series(name, _episode(rng))) for _ in range(2000)])
    rates = []
    for _ in range(splits):
        order = rng.permutation(len(peaks))
        threshold = conformal_threshold(peaks[order[:calibration]], alpha)
        rates.append(np.mean(peaks[order[calibration:]] > threshold))
    # the guarantee is on the mean over splits: alpha at most; 1/(N+1) below it at most
    assert np.mean(rates) <= alpha + 0.01
    assert np.mean(rates) >= alpha - 1.0 / (calibration + 1) - 0.01  # not vacuous


@pytest.mark.parametrize("name", NAMES)
def test_a_statistic_sees_only_the_past(name: str) -> None:
    rng = np.random.default_rng(1)
    x = _episode(rng)
    changed = x.copy()
    changed[50:] = rng.uniform(0.0, 5.0, len(x) - 50)
    np.testing.assert_array_equal(alarm_series(name, x)[:50], alarm_series(name, changed)[:50])
    assert (
        np.isnan(alarm_series(name, x)[:4]).all() and np.isfinite(alarm_series(name, x)[4:]).all()
    )


def test_the_running_mean_and_the_cusum_by_hand() -> None:
    x = np.array([np.nan, 1.0, 3.0, np.nan, 5.0, 0.0])
    np.testing.assert_allclose(RunningMean(2).series(x), [np.nan, 1.0, 2.0, 2.0, 4.0, 2.5])
    np.testing.assert_allclose(Cusum(1.0).series(x), [np.nan, 0.0, 2.0, 2.0, 6.0, 5.0])


@pytest.mark.parametrize("name", NAMES)
def test_a_score_above_the_limit_is_exactly_a_statistic_above_the_threshold(name: str) -> None:
    """What an online monitor shows (the score against the step's limit) alarms where the
    statistic crosses the threshold, step for step."""
    rng = np.random.default_rng(3)
    for threshold in (0.5, 1.0, 2.5):
        x = _episode(rng)
        x[70:] += rng.uniform(0.0, 2.0)
        state = accumulator(name)
        for value in x:
            limit = state.limit(threshold)
            after = state.push(value)
            if np.isfinite(value):
                assert (value > limit) == (after > threshold), (value, limit, after)


def test_a_statistic_with_a_scale_of_its_own_needs_normalised_scores() -> None:
    check_statistic("mean3", "episode", "wrist")
    check_statistic("cusum", "progress", "wrist")
    for kind, view in (("episode", "wrist"), ("progress", "both")):
        with pytest.raises(ValueError, match="cusum needs one camera view"):
            check_statistic("cusum", kind, view)


def test_accumulating_statistics_cross_a_modest_steady_rise_sooner() -> None:
    """A failure that lifts the score by a third of its spread from step 60: at the same alpha the
    CUSUM and the running mean alarm sooner than the score itself, in the median."""
    rng = np.random.default_rng(2)
    alpha, onset = 0.05, 60
    successes = [_episode(rng) for _ in range(39)]
    failures = []
    for _ in range(40):
        x = _episode(rng)[:100]
        while len(x) < 100:
            x = _episode(rng)[:100]
        x[onset:] += 0.25
        failures.append(x)

    def median_delay(name: str) -> float:
        threshold = conformal_threshold(
            [np.nanmax(alarm_series(name, s)) for s in successes], alpha
        )
        delays = []
        for x in failures:
            above = np.flatnonzero(np.nan_to_num(alarm_series(name, x), nan=-np.inf) > threshold)
            after = above[above >= onset]
            delays.append(after[0] - onset if len(after) else np.inf)
        return float(np.median(delays))

    assert median_delay("cusum") < median_delay("score")
    assert median_delay("mean3") < median_delay("score")
