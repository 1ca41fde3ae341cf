"""The arm's motion as sampled (every physics step of the twin, every state message of an arm over
the bridge): a log, and what it says of a stop: when the arm came to rest, how far the tool tip
travelled and how fast it braked, how far the arm lagged its setpoint, and whether the commanded
and measured motion kept the PSM's limits. It needs only the arm protocol (`intervene.arm`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from intervene.controllers import JointLimits

REST_SPEED = np.array([1e-3, 1e-3, 1e-4, 1e-3, 1e-3, 1e-3])
"""A joint is at rest below this measured speed (rad/s; insertion m/s)."""
REST_TIME = 0.1
"""The arm is at rest once every joint has been for this long (s: one control period), in
consecutive samples (`rest_samples`)."""
TOLERANCE = 1e-6
"""Relative slack of a limit check (floating-point rounding)."""
SETTLE_LIMIT = 1.0
"""Seconds the supervisor waits after an intervention's motion for the arm to come to rest before
it enters the final state anyway (the rest then missing from `metrics.json`)."""
INSERTION = 2


@dataclass
class MotionLog:
    """Every sample since the episode's start, at `rate` Hz: the tool tip's world position
    `(N, 3)`, the measured joint positions and velocities and the setpoint's, each `(N, 6)`.
    `record(psm)` takes a sample: after every physics step of the twin (a world substep hook),
    or at every state message of an arm over the bridge (`lab.crtk.watch`)."""

    rate: float
    tip: list[np.ndarray] = field(default_factory=list)
    position: list[np.ndarray] = field(default_factory=list)
    velocity: list[np.ndarray] = field(default_factory=list)
    setpoint: list[np.ndarray] = field(default_factory=list)
    setpoint_velocity: list[np.ndarray] = field(default_factory=list)

    def record(self, psm) -> None:  # type: ignore[no-untyped-def]
        measured, commanded = psm.measured_js(), psm.setpoint_js()
        self.tip.append(psm.measured_cp()[:3, 3].copy())
        self.position.append(measured.position)
        self.velocity.append(measured.velocity)
        self.setpoint.append(commanded.position)
        self.setpoint_velocity.append(commanded.velocity)

    def __len__(self) -> int:
        return len(self.tip)

    def arrays(self, start: int, stop: int | None = None) -> dict[str, np.ndarray]:
        """The log from physics step `start` (up to `stop`) as arrays."""
        return {
            name: np.array(getattr(self, name)[start:stop])
            for name in ("tip", "position", "velocity", "setpoint", "setpoint_velocity")
        }


def derivative(x: np.ndarray, order: int, rate: float) -> np.ndarray:
    """The `order`-th finite difference of samples `(N, ...)` at `rate` Hz, per second."""
    for _ in range(order):
        x = np.diff(x, axis=0) * rate
    return x


def rest_samples(rate: float) -> int:
    """`REST_TIME` in samples at `rate` Hz."""
    return max(1, round(REST_TIME * rate))


def rest_index(velocity: np.ndarray, rate: float) -> int | None:
    """The first sample of `velocity` `(N, 6)` at `rate` Hz from which every joint stays below
    `REST_SPEED` for `REST_TIME`; None if the arm never rests that long."""
    still = np.all(np.abs(velocity) < REST_SPEED, axis=1)
    need, run = rest_samples(rate), 0
    for i, at_rest in enumerate(still):
        run = run + 1 if at_rest else 0
        if run == need:
            return i - need + 1
    return None


def at_rest(log: MotionLog) -> bool:
    """Whether every joint has been below `REST_SPEED` for the last `REST_TIME`."""
    need = rest_samples(log.rate)
    recent = np.array(log.velocity[-need:])
    return len(log) >= need and rest_index(recent, log.rate) == 0


def settled(log: MotionLog, waited: float) -> bool:
    """Whether an intervention whose motion ended `waited` s ago may enter its final state: the
    arm is at rest (`at_rest`), or `SETTLE_LIMIT` s have passed, so that an operator takes over
    a resting arm (`waited` counted in control periods or from stamps: a nanosecond's rounding
    does not matter)."""
    return at_rest(log) or waited >= SETTLE_LIMIT - 1e-9


def _peak(values: np.ndarray, limits: np.ndarray) -> float:
    return float(np.max(np.abs(values) / limits)) if len(values) else 0.0


def stop_metrics(
    log: MotionLog, delivery: int, limits: JointLimits, end: int | None = None
) -> dict:
    """What the log says of the stop that began at sample `delivery` (the alarm's delivery; a
    physics step in the twin's own log), read from the sample before it so that the switch
    itself is seen: `rest_s` (from there; None if the arm never rested), `distance_mm` (the
    tool tip's path until rest, or until the log ends), peak tip deceleration and jerk, peaks of
    the commanded and of the measured joint motion as fractions of the limits, the largest
    tracking error (rotary joints in rad, insertion in mm), and whether the limits held. With
    `end` (the physics step an operator took over) the stop is read up to there."""
    samples, rate = log.arrays(max(delivery - 1, 0), end), log.rate
    rest = rest_index(samples["velocity"], rate)
    end = len(samples["tip"]) if rest is None else rest + 1
    tip = samples["tip"][:end]
    path = float(np.linalg.norm(np.diff(tip, axis=0), axis=1).sum()) if end > 1 else 0.0
    tip_acceleration = np.linalg.norm(derivative(tip, 2, rate), axis=1)
    tip_jerk = np.linalg.norm(derivative(tip, 3, rate), axis=1)
    commanded = samples["setpoint_velocity"][:end]
    measured = samples["velocity"][:end]
    peaks = {
        "velocity": _peak(commanded, limits.velocity),
        "acceleration": _peak(derivative(commanded, 1, rate), limits.acceleration),
        "jerk": _peak(derivative(commanded, 2, rate), limits.jerk),
    }
    measured_peaks = {
        "velocity": _peak(measured, limits.velocity),
        "acceleration": _peak(derivative(measured, 1, rate), limits.acceleration),
        "jerk": _peak(derivative(measured, 2, rate), limits.jerk),
    }
    error = np.abs(samples["setpoint"][:end] - samples["position"][:end])
    rotary = [j for j in range(error.shape[1]) if j != INSERTION] if len(error) else []
    setpoint = samples["setpoint"][:end]
    inside = bool(
        np.all(setpoint >= limits.lower - TOLERANCE)
        and np.all(setpoint <= limits.upper + TOLERANCE)
    )
    return {
        "rest_s": None if rest is None else round(rest / rate, 4),
        "distance_mm": round(path * 1e3, 3),
        "peak_tip_deceleration_m_s2": round(float(tip_acceleration.max(initial=0.0)), 4),
        "peak_tip_jerk_m_s3": round(float(tip_jerk.max(initial=0.0)), 2),
        "commanded_peak_fraction": peaks,
        "measured_peak_fraction": measured_peaks,
        "largest_tracking_error": {
            "rad": float(error[:, rotary].max(initial=0.0)) if len(error) else 0.0,
            "insertion_mm": float(error[:, INSERTION].max(initial=0.0)) * 1e3
            if len(error)
            else 0.0,
        },
        "commanded_within_limits": inside and all(p <= 1.0 + TOLERANCE for p in peaks.values()),
        "measured_velocity_within_limits": measured_peaks["velocity"] <= 1.0 + TOLERANCE,
    }
