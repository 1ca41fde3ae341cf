"""The supervisor's guard on an intervention's controller: every setpoint it commands is checked
before it reaches the arm, and a controller that raises, returns a non-finite value or commands
beyond the PSM's limits is replaced by the built-in `Pause` from its last good setpoint.

The limits are checked as `intervene.motion.stop_metrics` reads a stop: the setpoint's position
within the joint limits, its velocity within the velocity limits and, for a motion that promises
it (`InterventionKind.jerk_limited`), the finite differences of the velocity within the
acceleration and jerk limits, at the controller's tick period.
"""

from __future__ import annotations

import numpy as np

from intervene.controllers import Intervention, JointLimits, JointSample, Pause
from intervene.interventions import InterventionKind, MotionSettings

TOLERANCE = 1e-6
"""Relative slack of a limit check (floating-point rounding), as the stop's metrics allow."""


class GuardedIntervention:
    """An `Intervention` whose every setpoint is checked (see the module docstring); `fault` says
    why the controller was replaced by the pause, None while it was not."""

    def __init__(
        self, controller: Intervention, limits: JointLimits, dt: float, jerk_limited: bool
    ) -> None:
        self.controller, self.limits, self.dt = controller, limits, dt
        self.jerk_limited = jerk_limited
        self.name = str(getattr(controller, "name", type(controller).__name__))
        self.fault: str | None = None
        self._acceleration: np.ndarray | None = None
        """The last good tick's velocity difference per second (None before the first)."""

    def step(self, state: JointSample) -> tuple[JointSample, bool]:
        if self.fault is not None:
            return self.controller.step(state)
        try:
            sample, done = self.controller.step(state)
            problem = self._check(state, sample)
        except Exception as error:  # noqa: BLE001  (a failing controller must not keep the arm)
            problem, sample, done = f"raised {type(error).__name__}: {error}", state, False
        if problem is None:
            self._acceleration = (np.asarray(sample.velocity) - state.velocity) / self.dt
            return sample, bool(done)
        self.fault = f"intervention {self.name} {problem}: paused from its last good setpoint"
        self.controller = Pause(self.limits, self.dt)
        previous = (
            np.zeros_like(state.position) if self._acceleration is None else self._acceleration
        )
        return self.controller.step(JointSample(state.position, state.velocity, previous))

    def _check(self, state: JointSample, sample: JointSample) -> str | None:
        """Why `sample`, commanded after `state` (the last setpoint), is refused, or None."""
        position = np.asarray(sample.position, dtype=float)
        velocity = np.asarray(sample.velocity, dtype=float)
        n = len(self.limits.lower)
        if position.shape != (n,) or velocity.shape != (n,):
            return f"returned a setpoint of shape {position.shape}, {velocity.shape}, not ({n},)"
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))):
            return "returned a non-finite setpoint"
        slack = 1.0 + TOLERANCE
        lower, upper = self.limits.lower, self.limits.upper
        if np.any(position < lower - TOLERANCE) or np.any(position > upper + TOLERANCE):
            return "commanded a position beyond the joint limits"
        if np.any(np.abs(velocity) > self.limits.velocity * slack):
            return "commanded a velocity beyond the limits"
        if not self.jerk_limited:
            return None
        acceleration = (velocity - state.velocity) / self.dt
        if np.any(np.abs(acceleration) > self.limits.acceleration * slack):
            return "commanded an acceleration beyond the limits"
        before = np.zeros_like(acceleration) if self._acceleration is None else self._acceleration
        if np.any(np.abs(acceleration - before) / self.dt > self.limits.jerk * slack):
            return "commanded a jerk beyond the limits"
        return None


def guarded(
    kind: InterventionKind, limits: JointLimits, dt: float, settings: MotionSettings
) -> GuardedIntervention:
    """The controller of `kind`'s motion under the guard (a motion that cannot be built is a
    fault: the pause acts at once)."""
    assert kind.motion is not None, f"{kind.name} has no motion"
    try:
        controller = kind.motion(limits, dt, settings)
    except Exception as error:  # noqa: BLE001  (a plug-in's motion that cannot be built)
        guard = GuardedIntervention(Pause(limits, dt), limits, dt, True)
        guard.name = kind.name
        guard.fault = (
            f"intervention {kind.name} raised {type(error).__name__}: {error} when built: "
            "paused from its last good setpoint"
        )
        return guard
    guard = GuardedIntervention(controller, limits, dt, kind.jerk_limited)
    guard.name = kind.name
    return guard
