"""Ruckig trajectories stay within velocity, acceleration and jerk limits and end at rest."""

from __future__ import annotations

import numpy as np

from twin.constants import ACCELERATION_LIMITS, JERK_LIMITS, PHYSICS_HZ, VELOCITY_LIMITS
from twin.trajectory import JointTrajectory


def test_trajectory_respects_limits_and_ends_at_goal_at_rest() -> None:
    rng = np.random.default_rng(0)
    dt = 1.0 / PHYSICS_HZ
    limits = (VELOCITY_LIMITS, ACCELERATION_LIMITS, JERK_LIMITS)
    for _ in range(5):
        start, goal = rng.uniform(-0.5, 0.5, size=(2, 6))
        velocity = rng.uniform(-0.5, 0.5, size=6) * VELOCITY_LIMITS
        traj = JointTrajectory(start, velocity, np.zeros(6), goal, limits, dt)
        samples = []
        while not traj.done:
            samples.append(traj.step())
            assert len(samples) < 10 * PHYSICS_HZ
        pos, vel, acc = (np.array(x) for x in zip(*samples, strict=True))
        assert np.all(np.abs(vel) <= VELOCITY_LIMITS * (1 + 1e-6) + np.abs(velocity))
        assert np.all(np.abs(acc) <= ACCELERATION_LIMITS * (1 + 1e-6))
        jerk = np.diff(acc, axis=0) / dt
        assert np.all(np.abs(jerk) <= JERK_LIMITS * (1 + 1e-3))
        np.testing.assert_allclose(pos[-1], goal, atol=1e-9)
        np.testing.assert_allclose(vel[-1], 0.0, atol=1e-9)
        assert traj.duration > 0.0
