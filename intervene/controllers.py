"""Jerk-limited intervention controllers on ruckig, speaking only the arm protocol.

A controller is ticked at a fixed period `dt` (the twin ticks it at every physics step, 240 Hz);
each `step(state)` returns the joint setpoint (position and velocity) for this tick and whether
it is done. Setpoints always respect the joint position limits and the velocity, acceleration and
jerk limits given in `JointLimits`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, RuckigError


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits `(n,)`: position bounds and max velocity, acceleration and jerk."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.lower)
        for name in ("upper", "velocity", "acceleration", "jerk"):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"limits differ in length: lower has {n}, {name} has {len(getattr(self, name))}"
                )
        if (
            np.any(self.upper < self.lower)
            or np.any(self.velocity <= 0)
            or np.any(self.acceleration <= 0)
            or np.any(self.jerk <= 0)
        ):
            raise ValueError(
                "limits must have lower <= upper and positive velocity, acceleration, jerk"
            )


@dataclass(frozen=True)
class JointSample:
    """A joint state or setpoint `(n,)` each."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


class Intervention(Protocol):
    name: str

    def step(self, state: JointSample) -> tuple[JointSample, bool]:
        """The setpoint for this tick given the arm's state, and whether the motion is over."""
        ...


NUDGE = 1e-12
"""m or rad a position goal moves towards the start when ruckig cannot plan it exactly."""


class _Ruckig:
    """One ruckig generator over `n` joints within `limits`, advanced every `dt`."""

    def __init__(
        self, start: JointSample, limits: JointLimits, dt: float, interface: ControlInterface
    ) -> None:
        n = len(limits.lower)
        self.limits = limits
        self.otg, self.inp, self.out = Ruckig(n, dt), InputParameter(n), OutputParameter(n)
        self.inp.control_interface = interface
        # Start from a state inside the limits the trajectory must respect.
        position = np.clip(start.position, limits.lower, limits.upper)
        velocity = np.clip(start.velocity, -limits.velocity, limits.velocity)
        acceleration = np.clip(start.acceleration, -limits.acceleration, limits.acceleration)
        # An acceleration that would carry the velocity past its limit before the jerk limit can
        # bring it to zero is reduced to the largest that does not (|v| + a^2 / 2j <= v_max).
        room = np.sqrt(2.0 * limits.jerk * np.maximum(limits.velocity - np.abs(velocity), 0.0))
        speeding_up = np.sign(acceleration) == np.sign(velocity)
        acceleration = np.where(speeding_up, np.clip(acceleration, -room, room), acceleration)
        self.inp.current_position = position.tolist()
        self.inp.current_velocity = velocity.tolist()
        self.inp.current_acceleration = acceleration.tolist()
        self.inp.max_velocity = limits.velocity.tolist()
        self.inp.max_acceleration = limits.acceleration.tolist()
        self.inp.max_jerk = limits.jerk.tolist()
        self.inp.target_velocity = [0.0] * n
        self.inp.target_acceleration = [0.0] * n
        self.done = False

    def step(self) -> JointSample:
        try:
            result = self.otg.update(self.inp, self.out)
        except RuckigError:
            # ruckig 0.19 fails on some exact boundaries between its profiles (a 25 mm retract
            # from rest on the insertion joint): the same goal a picometre nearer plans.
            goal, here = np.array(self.inp.target_position), np.array(self.inp.current_position)
            self.inp.target_position = (goal + NUDGE * np.sign(here - goal)).tolist()
            result = self.otg.update(self.inp, self.out)
        if result not in (Result.Working, Result.Finished):
            raise RuntimeError(f"ruckig could not plan the intervention: {result}")
        self.done = result == Result.Finished
        self.out.pass_to_input(self.inp)
        position = np.clip(np.array(self.out.new_position), self.limits.lower, self.limits.upper)
        return JointSample(
            position, np.array(self.out.new_velocity), np.array(self.out.new_acceleration)
        )


def _at_rest(sample: JointSample) -> JointSample:
    zero = np.zeros_like(sample.position)
    return JointSample(sample.position, zero, zero.copy())


class Pause:
    """Bring the arm to rest from its current state (position, velocity, acceleration) along a
    ruckig velocity-interface trajectory within the limits; then hold the rest position."""

    name = "pause"

    def __init__(self, limits: JointLimits, dt: float) -> None:
        self.limits, self.dt = limits, dt
        self._otg: _Ruckig | None = None
        self._rest: JointSample | None = None

    @property
    def at_rest(self) -> bool:
        return self._rest is not None

    def step(self, state: JointSample) -> tuple[JointSample, bool]:
        if self._rest is not None:
            return self._rest, True
        if self._otg is None:
            self._otg = _Ruckig(state, self.limits, self.dt, ControlInterface.Velocity)
        sample = self._otg.step()
        if self._otg.done:
            self._rest = _at_rest(sample)
            return self._rest, True
        return sample, False


class Hold:
    """The dVRK's PAUSED: keep the setpoint the arm has at once, at rest. Not jerk-limited: the
    arm stops as fast as its motors brake it."""

    name = "hold"

    def __init__(self, limits: JointLimits, dt: float) -> None:
        self.limits, self.dt = limits, dt
        self._rest: JointSample | None = None

    def step(self, state: JointSample) -> tuple[JointSample, bool]:
        if self._rest is None:
            self._rest = _at_rest(state)
        return self._rest, True


class Retract:
    """Pause, then withdraw the instrument along its shaft: the insertion joint (index
    `insertion`) decreases by `distance` (never past its lower limit) along a ruckig trajectory
    to rest, every other joint held where the pause left it; then hold."""

    name = "retract"

    def __init__(
        self, limits: JointLimits, dt: float, insertion: int = 2, distance: float = 0.020
    ) -> None:
        if distance < 0:
            raise ValueError(f"retract distance must be >= 0, got {distance}")
        self.limits, self.dt, self.insertion, self.distance = limits, dt, insertion, distance
        self.pause = Pause(limits, dt)
        self._otg: _Ruckig | None = None
        self._rest: JointSample | None = None

    def step(self, state: JointSample) -> tuple[JointSample, bool]:
        if self._rest is not None:
            return self._rest, True
        if not self.pause.at_rest:
            sample, _ = self.pause.step(state)
            return sample, False
        if self._otg is None:
            start = self.pause.step(state)[0]
            self._otg = _Ruckig(start, self.limits, self.dt, ControlInterface.Position)
            goal = start.position.copy()
            goal[self.insertion] = max(
                self.limits.lower[self.insertion], goal[self.insertion] - self.distance
            )
            self._otg.inp.target_position = goal.tolist()
        sample = self._otg.step()
        if self._otg.done:
            self._rest = _at_rest(sample)
            return self._rest, True
        return sample, False
