"""CRTK semantics of the twin's PSM: move, hold, servo, Cartesian goals, refusals."""

from __future__ import annotations

import numpy as np
import pytest
from dvrk_dh import dh_fk

from twin import CommandError, World
from twin.constants import (
    CONTROL_PERIOD,
    JOINT_LOWER,
    JOINT_UPPER,
    PHYSICS_HZ,
    SUBSTEPS,
    VELOCITY_LIMITS,
)

GOAL = np.array([0.3, -0.25, 0.15, 0.8, 0.4, -0.3])


def run_until_idle(world: World, limit: int = 100) -> int:
    steps = 0
    while world.psm.is_busy() or world.psm.jaw.is_busy():
        world.step()
        steps += 1
        assert steps < limit
    return steps


def test_move_jp_reaches_the_goal_and_ends_at_rest(world: World) -> None:
    psm = world.psm
    psm.move_jp(GOAL)
    assert psm.is_busy()
    steps = 0
    while psm.is_busy():
        world.step()
        steps += 1
        assert np.all(np.abs(psm.measured_js().velocity) <= VELOCITY_LIMITS * 1.01)
        assert np.all(np.abs(psm.setpoint_js().velocity) <= VELOCITY_LIMITS * (1 + 1e-6))
        assert steps < 60
    world.step()
    js = psm.measured_js()
    np.testing.assert_allclose(js.position, GOAL, atol=1e-4)
    np.testing.assert_allclose(js.velocity, 0.0, atol=1e-3)
    np.testing.assert_allclose(psm.setpoint_js().position, GOAL, atol=1e-12)


def test_hold_keeps_the_pose(world: World) -> None:
    psm = world.psm
    psm.move_jp(GOAL)
    for _ in range(4):  # stop mid-motion
        world.step()
    psm.hold()
    assert not psm.is_busy()
    held = psm.setpoint_js().position
    for _ in range(5):
        world.step()
    before = psm.measured_cp()
    for _ in range(10):
        world.step()
    np.testing.assert_allclose(psm.setpoint_js().position, held)
    np.testing.assert_allclose(psm.measured_js().position, held, atol=1e-4)
    np.testing.assert_allclose(psm.measured_cp(), before, atol=1e-6)


def test_servo_cp_reaches_the_pose(world: World) -> None:
    psm = world.psm
    target = psm.measured_cp()
    target[:3, 3] += [0.01, -0.008, -0.012]
    psm.servo_cp(target)
    for _ in range(5):
        world.step()
    reached = psm.measured_cp()
    assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) <= 1e-4
    np.testing.assert_allclose(reached[:3, :3], target[:3, :3], atol=1e-3)


def test_move_cp_reaches_the_pose_and_servo_jr_is_relative(world: World) -> None:
    psm = world.psm
    target = psm.measured_cp()
    target[:3, 3] += [-0.015, 0.01, -0.01]
    psm.move_cp(target)
    run_until_idle(world)
    world.step()
    assert np.linalg.norm(psm.measured_cp()[:3, 3] - target[:3, 3]) <= 1e-4
    before = psm.setpoint_js().position
    psm.servo_jr(np.array([0.05, 0.0, 0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(psm.setpoint_js().position, before + [0.05, 0, 0, 0, 0, 0])


def test_local_measured_cp_is_the_dh_pose_and_measured_cp_its_world_pose(world: World) -> None:
    psm = world.psm
    psm.move_jp(GOAL)
    run_until_idle(world)
    q = psm.measured_js().position
    np.testing.assert_allclose(psm.local_measured_cp(), dh_fk(q), atol=1e-6)
    np.testing.assert_allclose(psm.measured_cp(), world.world_from_rcm @ dh_fk(q), atol=1e-5)


@pytest.mark.parametrize("bad", [np.full(6, np.nan), np.array([0, 0, np.inf, 0, 0, 0.0])])
def test_non_finite_commands_are_refused_and_change_nothing(world: World, bad: np.ndarray) -> None:
    psm = world.psm
    before = psm.setpoint_js().position
    for command in (psm.servo_jp, psm.move_jp, psm.servo_jr):
        with pytest.raises(CommandError, match="non-finite"):
            command(bad)
    with pytest.raises(CommandError):
        psm.servo_cp(np.full((4, 4), np.nan))
    with pytest.raises(CommandError, match="non-finite"):
        psm.jaw.servo_jp(float("nan"))
    with pytest.raises(CommandError, match="shape"):
        psm.servo_jp(np.zeros(5))
    np.testing.assert_array_equal(psm.setpoint_js().position, before)
    assert not psm.is_busy()


def test_goals_beyond_the_limits_are_clipped_and_counted(world: World) -> None:
    psm = world.psm
    psm.servo_jp(JOINT_UPPER + 1.0)
    np.testing.assert_array_equal(psm.setpoint_js().position, JOINT_UPPER)
    psm.move_jp(JOINT_LOWER - 1.0)
    run_until_idle(world, limit=200)
    np.testing.assert_allclose(psm.setpoint_js().position, JOINT_LOWER, atol=1e-9)
    assert np.all(psm.measured_js().position >= JOINT_LOWER - 1e-3)
    assert psm.clipped_goals == 2
    beyond = (JOINT_LOWER + JOINT_UPPER) / 2
    beyond[0] = JOINT_UPPER[0] + 0.1
    psm.interpolate_jp(beyond)
    psm.interpolate_jp((JOINT_LOWER + JOINT_UPPER) / 2)  # inside: not counted
    assert psm.clipped_goals == 3


def test_jaw_moves_opens_and_clips(world: World) -> None:
    jaw = world.psm.jaw
    jaw.move_jp(0.8)
    assert jaw.is_busy()
    run_until_idle(world)
    world.step()
    assert jaw.measured_js().position[0] == pytest.approx(0.8, abs=2e-3)
    jaw.servo_jp(5.0)
    assert jaw.setpoint_js().position[0] == pytest.approx(np.deg2rad(80.0))


def test_interpolate_jp_moves_the_setpoint_linearly_with_its_velocity_fed_forward(
    world: World,
) -> None:
    psm = world.psm
    start = psm.setpoint_js().position
    goal = start + np.array([0.05, -0.03, 0.004, 0.2, -0.1, 0.05])
    psm.interpolate_jp(goal)
    expected_velocity = (goal - start) / CONTROL_PERIOD
    seen = []
    world.substep_hooks.append(lambda _step: seen.append(psm.setpoint_js()))
    world.step()
    positions = np.array([s.position for s in seen])
    np.testing.assert_allclose(
        np.diff(positions, axis=0) * PHYSICS_HZ,
        np.tile(expected_velocity, (SUBSTEPS - 1, 1)),
        rtol=1e-9,
        atol=1e-9,
    )
    np.testing.assert_allclose(positions[-1], goal, atol=1e-12)
    np.testing.assert_allclose(seen[-1].velocity, expected_velocity)  # still moving on arrival
    world.step()  # no new goal: the setpoint stops there
    np.testing.assert_allclose(psm.setpoint_js().velocity, 0.0)
    np.testing.assert_allclose(psm.setpoint_js().position, goal, atol=1e-12)


def test_interpolate_jp_clips_its_speed_and_reaches_a_far_goal_later(world: World) -> None:
    psm = world.psm
    start = psm.setpoint_js().position
    goal = start + np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.0])  # 4 rad/s asked, 1.57 allowed
    psm.interpolate_jp(goal)
    assert psm.setpoint_js().velocity[0] == pytest.approx(VELOCITY_LIMITS[0])
    periods = 0
    while not np.allclose(psm.setpoint_js().position, goal, atol=1e-12):
        world.step()
        periods += 1
        assert np.all(np.abs(psm.measured_js().velocity) <= VELOCITY_LIMITS * 1.01)
    assert periods == int(np.ceil(0.4 / (VELOCITY_LIMITS[0] * CONTROL_PERIOD)))


def test_a_stream_of_interpolated_goals_keeps_the_arm_moving_between_them(world: World) -> None:
    """At every control boundary of a 10 Hz stream the measured joint speed is the commanded
    one (with `servo_jp` the arm stood still there)."""
    psm = world.psm
    velocity = np.array([0.3, -0.2, 0.01, 0.5, 0.3, -0.3])
    ratios = []
    for _ in range(8):
        psm.interpolate_jp(psm.setpoint_js().position + velocity * CONTROL_PERIOD)
        world.step()
        ratios.append(psm.measured_js().velocity / velocity)
    assert np.min(ratios[2:]) >= 0.8
