"""Jerk-limited point-to-point joint trajectories with ruckig, sampled at a fixed period."""

from __future__ import annotations

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig


class JointTrajectory:
    """A ruckig trajectory from a joint state `(n,)` to a goal at rest, within per-joint
    velocity, acceleration and jerk limits; `step()` returns the next sample, every `dt` s."""

    def __init__(
        self,
        position: np.ndarray,
        velocity: np.ndarray,
        acceleration: np.ndarray,
        goal: np.ndarray,
        limits: tuple[np.ndarray, np.ndarray, np.ndarray],
        dt: float,
    ) -> None:
        n = len(goal)
        self._otg = Ruckig(n, dt)
        self._inp = InputParameter(n)
        self._out = OutputParameter(n)
        self._inp.current_position = list(map(float, position))
        self._inp.current_velocity = list(map(float, velocity))
        self._inp.current_acceleration = list(map(float, acceleration))
        self._inp.target_position = list(map(float, goal))
        self._inp.target_velocity = [0.0] * n
        self._inp.target_acceleration = [0.0] * n
        vmax, amax, jmax = limits
        self._inp.max_velocity = list(map(float, vmax))
        self._inp.max_acceleration = list(map(float, amax))
        self._inp.max_jerk = list(map(float, jmax))
        self.done = False

    def step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance one period; returns (position, velocity, acceleration), each `(n,)`."""
        result = self._otg.update(self._inp, self._out)
        if result not in (Result.Working, Result.Finished):
            raise RuntimeError(f"ruckig failed to plan the trajectory: {result}")
        self.done = result == Result.Finished
        self._out.pass_to_input(self._inp)
        return (
            np.array(self._out.new_position),
            np.array(self._out.new_velocity),
            np.array(self._out.new_acceleration),
        )

    @property
    def duration(self) -> float:
        """Total duration of the trajectory in seconds (known after the first `step()`)."""
        return float(self._out.trajectory.duration)
