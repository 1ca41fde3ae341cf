"""Proprioception: the arm's tracking error as a failure score. At every control step the joint
target commanded for the period before against the joints measured at its end, per joint,
normalised by the largest error of the reference successes, the score the largest over joints.

An actuator fault (a joint that executes its command off by an offset, a joint that stalls) shows
in the measured state at once, long before the picture has changed; the real dVRK's PID flags a
tracking error too, but only of a joint off its own setpoint beyond its tolerances (the
watchdog's `TrackingWatch`, `intervene.supervisor`), which a setpoint executed off by an offset
never is. The score is a causal function of each rollout fitted on reference successes only. It
alarms beside the views' score, never alone, so the two are calibrated as one statistic
(`TrackingUnion`): a new success then alarms on either with probability at most alpha, as on
the views alone.

The jaw is left out: a jaw closed on an object stays open by the object's width, by design.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from monitor.calibration import conformal_threshold
from monitor.normalise import ViewTransform

ARM_JOINTS = 6
FLOOR = 2.0
"""The least tracking threshold, in units of the joints' scales: twice the largest error a
reference success showed. The successes' peaks sit just below 1 (a wrist joint's lag behind a
turn, the same in every episode), so a threshold calibrated near them lets a success that lags 2%
more alarm; a fault is tens of times over. The floor only removes alarms, so the false-alarm
guarantee holds as for the calibrated threshold alone."""
SCALE_FLOOR = 1e-4
"""The smallest per-joint scale (rad, m for the insertion): a joint that tracked perfectly in
every reference success (the insertion at rest) still gets a finite score."""


def tracking_errors(commanded: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """`(T, 6)`: row t the absolute difference of the arm joints' target commanded at step t - 1
    (`commanded` `(T, >= 6)`) and the joints measured at step t (`measured` `(T, >= 6)`); row 0,
    with no command before it, NaN."""
    commanded = np.asarray(commanded, dtype=float)[:, :ARM_JOINTS]
    measured = np.asarray(measured, dtype=float)[:, :ARM_JOINTS]
    errors = np.full(measured.shape, np.nan)
    errors[1:] = np.abs(commanded[:-1] - measured[1:])
    return errors


@dataclass(frozen=True)
class TrackingScale:
    """Each arm joint's nominal tracking error: the largest over the reference successes' steps
    (at least `SCALE_FLOOR`)."""

    values: tuple[float, ...]

    @staticmethod
    def fit(errors: Sequence[np.ndarray]) -> TrackingScale:
        """From reference successes' `tracking_errors` `(T_i, 6)`."""
        if not errors:
            raise ValueError("a tracking scale needs at least one reference success")
        largest = np.nanmax(np.concatenate([np.asarray(e, dtype=float) for e in errors]), axis=0)
        return TrackingScale(tuple(float(v) for v in np.maximum(largest, SCALE_FLOOR)))

    def score(self, errors: np.ndarray) -> np.ndarray:
        """`(T,)`: each step's largest error in units of its joint's scale (NaN at step 0)."""
        ratios = np.asarray(errors, dtype=float) / np.asarray(self.values)
        out = np.full(len(ratios), np.nan)
        seen = np.isfinite(ratios).any(axis=1)
        out[seen] = np.nanmax(ratios[seen], axis=1)
        return out


def tracking_threshold(peaks: Sequence[float] | np.ndarray, alpha: float) -> float:
    """The tracking score's threshold as an alarm alone (what the channel sees by itself), from
    calibration successes' episode peaks: their conformal threshold
    (`monitor.calibration.conformal_threshold`), at least `FLOOR`."""
    return max(conformal_threshold(peaks, alpha), FLOOR)


@dataclass(frozen=True)
class TrackingUnion:
    """The views' alarm series and the tracking score calibrated as one statistic, so that a
    success alarms on either with a probability of at most alpha (two channels each calibrated at
    alpha would alarm on up to twice alpha of the successes). Each rollout is a pair `(views'
    alarm series (T,), tracking score (T,))` of a success.

    The statistic is each step's larger surprise of the two (`monitor.normalise.ViewTransform`:
    `views` and `arm`, fitted per channel on reference successes' steps); the tracking score
    counts only above `FLOOR`, where it can alarm, so a success that never lags that far leaves
    the views' threshold their own."""

    views: ViewTransform
    arm: ViewTransform

    @staticmethod
    def fit(reference: Sequence[tuple[np.ndarray, np.ndarray]]) -> TrackingUnion:
        """From reference successes' pairs."""
        if not reference:
            raise ValueError("a union of alarms needs at least one reference success")
        views, arm = (
            np.concatenate([np.asarray(r[k], dtype=float) for r in reference]) for k in (0, 1)
        )
        return TrackingUnion(
            ViewTransform.fit(views[np.isfinite(views)]), ViewTransform.fit(arm[np.isfinite(arm)])
        )

    def peak(self, series: tuple[np.ndarray, np.ndarray]) -> float:
        """The statistic's episode maximum of one rollout's pair."""
        views, arm = (np.asarray(x, dtype=float) for x in series)
        counted = np.where(arm > FLOOR, self.arm(arm), np.nan)  # it alarms above FLOOR only
        return float(np.nanmax(np.fmax(self.views(views), counted)))

    def thresholds(
        self, calibration: Sequence[tuple[np.ndarray, np.ndarray]], alpha: float
    ) -> tuple[float, float]:
        """The thresholds `(views, tracking)`: the conformal threshold at `alpha` of the
        calibration successes' peaks (`peak`), in each channel's own units
        (`ViewTransform.limit`), the tracking one at least `FLOOR`."""
        surprise = conformal_threshold([self.peak(r) for r in calibration], alpha)
        return float(self.views.limit(surprise)), max(float(self.arm.limit(surprise)), FLOOR)


@dataclass(frozen=True)
class TrackingChannel:
    """The tracking score as an alarm beside the views': the joints' `scale` and the
    `threshold` of the score, calibrated together with the views' (`TrackingUnion`)."""

    scale: TrackingScale
    threshold: float

    def step_score(self, commanded: np.ndarray, measured: np.ndarray) -> float:
        """The score of one step: the joints `measured` `(>= 6,)` at it against the target
        `commanded` `(>= 6,)` at the step before."""
        error = np.abs(
            np.asarray(commanded, float)[:ARM_JOINTS] - np.asarray(measured, float)[:ARM_JOINTS]
        )
        return float(self.scale.score(error[None])[0])

    def alarm(self, score: float) -> str | None:
        """The alarm's reason where a step's `score` (`step_score`) lies beyond the threshold,
        else None."""
        if score > self.threshold:
            return f"arm tracking score {score:.3g} > {self.threshold:.3g}"
        return None
