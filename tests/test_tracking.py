"""The tracking-error channel (`monitor.tracking`): with the expert driving, an execution mismatch
(the yaw and pitch joints executing their commands off by 0.06-0.10 rad) raises it within 0.3 s
of the onset under a conformal threshold calibrated on successes, one period on at ten times any
success's peak, while the watchdog at the real dVRK's tolerance (a joint off its own setpoint)
rightly sees nothing: the setpoint itself is off."""

from __future__ import annotations

import numpy as np
import pytest

from intervene.supervisor import TrackingWatch
from lab.defaults import CALIBRATION_SEEDS, FAILURE_SEEDS, NOMINAL_SEEDS, REFERENCE_SEEDS
from lab.episode import ExpertDriver, TrackingKeeper, rollout
from monitor.calibration import conformal_threshold
from monitor.tracking import (
    FLOOR,
    TrackingScale,
    TrackingUnion,
    tracking_errors,
    tracking_threshold,
)
from scenarios import Scenario
from twin.constants import CONTROL_PERIOD, JOINT_NAMES, TRACKING_TOLERANCE


def _episodes(name: str, first: int, count: int) -> list[tuple[np.ndarray, int, bool]]:
    """`(tracking errors (T, 6), onset or -1, success)` of the expert's episodes; none of them
    raises the watchdog's tracking alarm."""
    scenario, kept, out = Scenario(name), TrackingKeeper(), []
    try:
        for seed in range(first, first + count):
            outcome = rollout(scenario, seed, ExpertDriver(), hooks=[kept], images=False)
            assert kept.watchdog is None, (name, seed, kept.watchdog)
            errors = tracking_errors(np.stack(kept.commanded), np.stack(kept.measured))
            onset = -1 if outcome.failure_onset is None else outcome.failure_onset
            out.append((errors, onset, bool(outcome.flags["success"])))
    finally:
        scenario.close()
    return out


@pytest.fixture(scope="module")
def episodes() -> dict[str, list[tuple[np.ndarray, int, bool]]]:
    return {
        "reference": _episodes("needle_pickup", REFERENCE_SEEDS, 2),
        "calibration": _episodes("needle_pickup", CALIBRATION_SEEDS, 4),
        "held_out": _episodes("needle_pickup", NOMINAL_SEEDS, 3),
        "mismatch": _episodes("needle_pickup/execution_mismatch", FAILURE_SEEDS, 3),
    }


def test_an_execution_mismatch_raises_the_tracking_score_at_once(episodes: dict) -> None:
    assert all(
        success for group in ("reference", "calibration") for _, _, success in episodes[group]
    )
    scale = TrackingScale.fit([e for e, _, _ in episodes["reference"]])
    peaks = [np.nanmax(scale.score(e)) for e, _, _ in episodes["calibration"]]
    threshold = tracking_threshold(peaks, alpha=0.2)
    assert threshold >= max(peaks)
    successes = [e for group in ("calibration", "held_out") for e, _, ok in episodes[group] if ok]
    nominal = max(np.nanmax(scale.score(e)) for e in successes)
    for errors, onset, _ in episodes["mismatch"]:
        score = scale.score(errors)
        above = np.flatnonzero(np.nan_to_num(score, nan=-np.inf) > threshold)
        assert onset >= 0 and len(above) and above[0] >= onset  # nothing before the fault
        assert (above[0] - onset) * CONTROL_PERIOD <= 0.3 + 1e-9, (onset, above[:3])
        assert score[onset + 1] > 10 * nominal  # one period on, far beyond any success's peak


def test_tracking_errors_pair_each_command_with_the_state_after_it() -> None:
    commanded = np.array([[0.1] * 7, [0.3] * 7, [0.0] * 7])
    measured = np.array([[0.0] * 7, [0.05] * 7, [0.2] * 7])
    errors = tracking_errors(commanded, measured)
    assert errors.shape == (3, 6) and np.isnan(errors[0]).all()
    np.testing.assert_allclose(errors[1:], [[0.05] * 6, [0.1] * 6])
    scale = TrackingScale.fit([errors])
    np.testing.assert_allclose(scale.score(errors)[1:], [0.5, 1.0])
    assert tracking_threshold([0.9, 1.0, 1.01, 0.95], alpha=0.2) == FLOOR  # a lag, not a fault
    assert tracking_threshold([0.9, 5.0, 3.0, 0.95], alpha=0.2) == 5.0


def test_the_watchdog_stops_a_joint_beyond_the_dvrks_tolerance_off_its_setpoint() -> None:
    watch = TrackingWatch(TRACKING_TOLERANCE, JOINT_NAMES)
    setpoint = np.array([0.1, -0.2, 0.12, 0.0, 0.3, -0.3])
    assert watch.check(setpoint, setpoint + 0.9 * TRACKING_TOLERANCE) is None
    blocked = setpoint.copy()
    blocked[2] -= 0.06  # the insertion held 6 cm short of its setpoint
    reason = watch.check(setpoint, blocked)
    assert reason == (
        "watchdog: tracking error: insertion measured 0.06 off its setpoint, beyond the "
        "tolerance 0.05"
    )


def test_a_study_rollout_keeps_the_measured_state_its_tracking_errors_need(expert_setup) -> None:  # type: ignore[no-untyped-def]
    (rollout,), _ = expert_setup.collect("nominal", REFERENCE_SEEDS, 1, True, 1, normalise=False)
    stored = type(rollout).load(expert_setup.rollout_path("needle_pickup/nominal", rollout.seed))
    ((expected, _, _),) = _episodes("needle_pickup", rollout.seed, 1)
    assert stored.states is not None and stored.states.shape == (len(stored.actions), 7)
    np.testing.assert_allclose(stored.tracking_errors(), expected, atol=1e-6)


def _pair(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A success's `(views' series (T,), tracking score (T,))`: two independent AR(1) series of a
    random length, the tracking one NaN at step 0 and mostly above `FLOOR`."""
    steps = int(rng.integers(60, 120))
    series = []
    for level, spread in ((0.6, 0.15), (2.5, 0.3)):
        x = np.empty(steps)
        x[0] = level
        for t in range(1, steps):
            x[t] = level + 0.7 * (x[t - 1] - level) + rng.normal(0.0, spread)
        series.append(np.abs(x))
    series[1][0] = np.nan
    return series[0], series[1]


def test_the_union_of_views_and_tracking_keeps_the_false_alarm_rate_at_most_alpha() -> None:
    """Calibrated as one statistic (`TrackingUnion`), a new success alarms on either channel
    with probability at most alpha over many splits of synthetic exchangeable episodes; each
    channel calibrated at alpha on its own alarms on far more."""
    rng = np.random.default_rng(0)
    alpha, calibration, splits = 0.1, 19, 300
    reference = [_pair(rng) for _ in range(19)]
    pairs = [_pair(rng) for _ in range(1500)]
    peaks = np.array([[np.nanmax(x) for x in pair] for pair in pairs])
    fitted, union, separate = TrackingUnion.fit(reference), [], []
    for _ in range(splits):
        order = rng.permutation(len(pairs))
        cal, test = order[:calibration], order[calibration:]
        views, arm = fitted.thresholds([pairs[i] for i in cal], alpha)
        union.append(np.mean((peaks[test, 0] > views) | (peaks[test, 1] > arm)))
        own = conformal_threshold(peaks[cal, 0], alpha), tracking_threshold(peaks[cal, 1], alpha)
        separate.append(np.mean((peaks[test, 0] > own[0]) | (peaks[test, 1] > own[1])))
    assert np.mean(union) <= alpha + 0.01
    assert np.mean(union) >= alpha - 1.0 / (calibration + 1) - 0.01  # not vacuous
    assert np.mean(separate) > alpha + 0.05
