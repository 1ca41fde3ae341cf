"""Proprioception: the arm's tracking error as a failure score. At every control step the joint
target commanded for the period before against the joints measured at its end, per joint,
normalised by the largest error of the reference successes, the score the largest over joints.

An actuator fault (a joint that executes its command off by an offset, a joint that stalls) shows
in the measured state at once, long before the picture has changed; the real dVRK's PID flags a
tracking error too, but only of a joint off its own setpoint beyond its tolerances (the
watchdog's `TrackingWatch`, `intervene.supervisor`), which a setpoint executed off by an offset
never is. The score is a causal function of each rollout fitted on reference successes only, so
the conformal threshold of its episode maxima keeps the false-alarm guarantee, as the world
model's scores do (`monitor.normalise`).

The jaw is left out: a jaw closed on an object stays open by the object's width, by design.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from monitor.calibration import conformal_threshold

ARM_JOINTS = 6
FLOOR = 2.0
"""The least tracking threshold, in units of the joints' scales: twice the largest error a
reference success showed. The successes' peaks sit just below 1 (a wrist joint's lag behind a
turn, the same in every episode), so their conformal threshold, the largest of N peaks, lies a
percent or two above it and a success that lags 2% more alarms; a fault is tens of times over.
The floor only removes alarms, so the false-alarm guarantee holds as for the conformal threshold
alone."""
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
    """The tracking score's threshold from calibration successes' episode peaks: their conformal
    threshold (`monitor.calibration.conformal_threshold`), at least `FLOOR`."""
    return max(conformal_threshold(peaks, alpha), FLOOR)


@dataclass(frozen=True)
class TrackingChannel:
    """The tracking score as an alarm of its own: the joints' `scale` and the `threshold` of
    the score's episode peaks (`tracking_threshold`), calibrated on successes; with the views'
    alarm beside it, a success alarms on either with probability at most the two levels' sum."""

    scale: TrackingScale
    threshold: float

    @staticmethod
    def fit(
        reference: Sequence[np.ndarray], calibration: Sequence[np.ndarray], alpha: float
    ) -> TrackingChannel:
        """From reference successes' `tracking_errors` `(T_i, 6)` (the scale) and calibration
        successes' (the threshold, at level `alpha`)."""
        scale = TrackingScale.fit(reference)
        peaks = [float(np.nanmax(scale.score(errors))) for errors in calibration]
        return TrackingChannel(scale, tracking_threshold(peaks, alpha))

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

    def to_json(self) -> dict[str, Any]:
        return {"scale": list(self.scale.values), "threshold": self.threshold}

    @staticmethod
    def from_json(record: Mapping[str, Any]) -> TrackingChannel:
        return TrackingChannel(TrackingScale(tuple(record["scale"])), float(record["threshold"]))
