"""What a motion log says of a stop: rest, distance, peaks, tracking error, limits."""

from __future__ import annotations

import numpy as np
import pytest

from intervene.motion import MotionLog, rest_index, rest_samples, stop_metrics
from lab.closed_loop.record import PSM_LIMITS
from twin.constants import PHYSICS_HZ


def braking_log(speed: float, deceleration: float, hold: int = 60) -> MotionLog:
    """A log of the yaw joint braking at `deceleration` from `speed` (rad/s), then at rest; the
    tool tip moving 0.1 m per rad along x."""
    log = MotionLog(PHYSICS_HZ)
    q, v = 0.0, speed
    for _ in range(int(speed / deceleration * PHYSICS_HZ) + hold):
        v = max(0.0, v - deceleration / PHYSICS_HZ)
        q += v / PHYSICS_HZ
        joints = np.array([q, 0.0, 0.1, 0.0, 0.0, 0.0])
        velocity = np.array([v, 0.0, 0.0, 0.0, 0.0, 0.0])
        log.tip.append(np.array([0.1 * q, 0.0, 0.0]))
        log.position.append(joints)
        log.velocity.append(velocity)
        log.setpoint.append(joints)
        log.setpoint_velocity.append(velocity)
    return log


def test_rest_is_the_first_of_enough_still_physics_steps() -> None:
    velocity = np.zeros((100, 6))
    velocity[:30, 0] = 0.5
    velocity[40, 2] = 2e-4  # a twitch of the insertion joint breaks the first still run
    assert rest_index(velocity, PHYSICS_HZ) == 41
    assert rest_index(velocity[: 41 + rest_samples(PHYSICS_HZ) - 1], PHYSICS_HZ) is None


def test_a_braking_stop_is_measured_from_the_delivery() -> None:
    speed, deceleration = 1.0, 1.2  # within the yaw limits (1.57 rad/s, 1.57 rad/s^2)
    stop = stop_metrics(braking_log(speed, deceleration), 0, PSM_LIMITS)
    assert stop["rest_s"] == pytest.approx(speed / deceleration, abs=2 / PHYSICS_HZ)
    travel = 0.1 * speed**2 / (2 * deceleration) * 1e3  # mm
    assert stop["distance_mm"] == pytest.approx(travel, rel=0.02)
    assert stop["peak_tip_deceleration_m_s2"] == pytest.approx(0.1 * deceleration, rel=0.05)
    assert stop["commanded_peak_fraction"]["velocity"] == pytest.approx(
        speed / PSM_LIMITS.velocity[0], rel=0.01
    )
    assert stop["largest_tracking_error"] == {"rad": 0.0, "insertion_mm": 0.0}
    assert stop["commanded_within_limits"] and stop["measured_velocity_within_limits"]


def test_a_stop_too_fast_for_the_velocity_limit_is_reported() -> None:
    stop = stop_metrics(braking_log(2.0, 1.0), 0, PSM_LIMITS)
    assert stop["commanded_peak_fraction"]["velocity"] > 1.0
    assert not stop["measured_velocity_within_limits"]
