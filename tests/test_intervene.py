"""Intervention controllers keep every limit and end at rest; the supervisor's transitions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from intervene.controllers import JointLimits, JointSample, Pause, Retract
from intervene.handoff import OPERATORS, make_operator, register_operator
from intervene.supervisor import WATCHDOG_FALLBACK, Mode, Supervisor
from twin.constants import (
    ACCELERATION_LIMITS,
    JERK_LIMITS,
    JOINT_LOWER,
    JOINT_UPPER,
    PHYSICS_HZ,
    VELOCITY_LIMITS,
)

LIMITS = JointLimits(JOINT_LOWER, JOINT_UPPER, VELOCITY_LIMITS, ACCELERATION_LIMITS, JERK_LIMITS)
DT = 1.0 / PHYSICS_HZ
unit = st.floats(-1.0, 1.0, allow_nan=False)
vectors = st.lists(unit, min_size=6, max_size=6).map(np.array)


def start_state(p: np.ndarray, v: np.ndarray, a: np.ndarray) -> JointSample:
    """Positions in the middle 60% of the range (room to stop), any velocity and acceleration
    within the limits."""
    middle = (JOINT_LOWER + JOINT_UPPER) / 2 + 0.3 * (JOINT_UPPER - JOINT_LOWER) * p
    return JointSample(middle, v * VELOCITY_LIMITS, a * ACCELERATION_LIMITS)


def stopping_bound(v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """An upper bound of each joint's travel until a jerk-limited stop from velocity `v` and
    acceleration `a` `(6,)`: the speed never exceeds |v| + a^2 / 2j, and the stop takes at most
    the time to turn the acceleration round, brake at full deceleration and ease off."""
    j, amax = JERK_LIMITS, ACCELERATION_LIMITS
    peak = np.abs(v) + a**2 / (2 * j)
    duration = 2 * np.abs(a) / j + peak / amax + 2 * amax / j
    return peak * duration


def stoppable_state(p: np.ndarray, v: np.ndarray, a: np.ndarray) -> JointSample:
    """Positions in the middle 80% of each range, velocities and accelerations within the limits,
    scaled down (per joint) until a stop inside the position limits surely exists."""
    span = JOINT_UPPER - JOINT_LOWER
    position = (JOINT_LOWER + JOINT_UPPER) / 2 + 0.4 * span * p
    velocity, acceleration = v * VELOCITY_LIMITS, a * ACCELERATION_LIMITS
    room = np.minimum(position - JOINT_LOWER, JOINT_UPPER - position)
    for _ in range(60):
        too_far = stopping_bound(velocity, acceleration) > room
        if not too_far.any():
            break
        velocity = np.where(too_far, 0.8 * velocity, velocity)
        acceleration = np.where(too_far, 0.8 * acceleration, acceleration)
    return JointSample(position, velocity, acceleration)


def run(controller, state: JointSample, limit: int = 20 * PHYSICS_HZ) -> list[JointSample]:  # type: ignore[no-untyped-def]
    samples = [state]
    for _ in range(limit):
        sample, done = controller.step(samples[-1])
        samples.append(sample)
        if done:
            return samples
    raise AssertionError("the controller never finished")


def assert_within_limits(samples: list[JointSample]) -> None:
    pos = np.array([s.position for s in samples[1:]])
    vel = np.array([s.velocity for s in samples[1:]])
    acc = np.array([s.acceleration for s in samples[1:]])
    assert np.all(pos >= JOINT_LOWER - 1e-12) and np.all(pos <= JOINT_UPPER + 1e-12)
    assert np.all(np.abs(vel) <= VELOCITY_LIMITS * (1 + 1e-6))
    assert np.all(np.abs(acc) <= ACCELERATION_LIMITS * (1 + 1e-6))
    jerk = np.diff(acc, axis=0) / DT
    assert np.all(np.abs(jerk) <= JERK_LIMITS * (1 + 1e-3))


def pause_stops_within_every_limit_and_ends_at_rest(p, v, a) -> None:  # type: ignore[no-untyped-def]
    samples = run(Pause(LIMITS, DT), stoppable_state(p, v, a))
    assert_within_limits(samples)
    np.testing.assert_allclose(samples[-1].velocity, 0.0, atol=1e-9)
    np.testing.assert_allclose(samples[-1].acceleration, 0.0, atol=1e-9)


@settings(max_examples=1_000, deadline=None)
@given(vectors, vectors, vectors)
def test_pause_stops_within_every_limit_and_ends_at_rest(p, v, a) -> None:  # type: ignore[no-untyped-def]
    pause_stops_within_every_limit_and_ends_at_rest(p, v, a)


@pytest.mark.slow
@settings(max_examples=10_000, deadline=None)
@given(vectors, vectors, vectors)
def test_pause_stops_within_every_limit_from_ten_thousand_states(p, v, a) -> None:  # type: ignore[no-untyped-def]
    pause_stops_within_every_limit_and_ends_at_rest(p, v, a)


@settings(max_examples=25, deadline=None)
@given(vectors, vectors, vectors, st.floats(0.0, 0.05))
def test_retract_withdraws_along_the_shaft_only(p, v, a, distance) -> None:  # type: ignore[no-untyped-def]
    controller = Retract(LIMITS, DT, distance=distance)
    samples = run(controller, start_state(p, v, a))
    assert_within_limits(samples)
    rest = controller.pause.step(samples[-1])[0].position
    end = samples[-1].position
    np.testing.assert_allclose(np.delete(end, 2), np.delete(rest, 2), atol=1e-9)
    assert end[2] == pytest.approx(max(0.0, rest[2] - distance), abs=1e-9)
    np.testing.assert_allclose(samples[-1].velocity, 0.0, atol=1e-9)


def test_retract_plans_where_ruckig_alone_fails() -> None:
    """25 mm from rest on the insertion joint sits on a boundary of ruckig 0.19's profiles (it
    raises there; hypothesis found it): the goal is nudged a picometre and planned."""
    rest = JointSample(np.array([0.0, 0.0, 0.12, 0.0, 0.0, 0.0]), np.zeros(6), np.zeros(6))
    samples = run(Retract(LIMITS, DT, distance=0.025), rest)
    assert_within_limits(samples)
    assert samples[-1].position[2] == pytest.approx(0.095, abs=1e-9)


def test_retract_never_passes_the_insertion_limit() -> None:
    state = JointSample(np.array([0.0, 0.0, 0.005, 0.0, 0.0, 0.0]), np.zeros(6), np.zeros(6))
    samples = run(Retract(LIMITS, DT, distance=0.02), state)
    assert samples[-1].position[2] == pytest.approx(0.0, abs=1e-12)
    assert min(s.position[2] for s in samples) >= 0.0


def test_supervisor_pauses_on_the_first_alarm() -> None:
    supervisor = Supervisor("pause")
    scores = [0.1, 0.2, 0.9, 0.3, 1.5]
    for step, score in enumerate(scores):
        supervisor.report(step, score > 0.5, "wm-nc wrist")
    assert supervisor.mode is Mode.INTERVENING and supervisor.alarm_step == 2
    assert not supervisor.policy_in_control
    supervisor.finished(7)
    assert supervisor.mode is Mode.PAUSED
    assert [(t.step, t.source, t.target) for t in supervisor.transitions] == [
        (2, Mode.NOMINAL, Mode.ALARM),
        (2, Mode.ALARM, Mode.INTERVENING),
        (7, Mode.INTERVENING, Mode.PAUSED),
    ]


@pytest.mark.parametrize(
    ("kind", "final"), [("retract", Mode.RETRACTED), ("handoff", Mode.HANDED_OFF)]
)
def test_each_intervention_has_its_final_state(kind: str, final: Mode) -> None:
    supervisor = Supervisor(kind)
    supervisor.report(4, True)
    supervisor.finished(9)
    assert supervisor.mode is final


def test_no_alarm_keeps_the_policy_in_control_and_none_only_records() -> None:
    quiet = Supervisor("pause")
    for step in range(20):
        quiet.report(step, False)
    assert quiet.mode is Mode.NOMINAL and quiet.transitions == []
    recording = Supervisor("none")
    recording.report(5, True)
    recording.report(6, True)
    assert recording.mode is Mode.ALARM and recording.policy_in_control
    assert len(recording.transitions) == 1 and recording.alarm_step == 5


def test_under_none_a_watchdog_fault_after_the_alarm_engages_the_pause() -> None:
    supervisor = Supervisor("none")
    supervisor.report(3, True, "wm-nc wrist score 9 > 2")
    assert not supervisor.hears("wm-nc wrist score 9 > 2") and supervisor.hears("watchdog: x")
    assert supervisor.watch(6, "policy", lambda: np.full(7, math.nan)) is None
    assert supervisor.mode is Mode.INTERVENING and supervisor.kind.name == WATCHDOG_FALLBACK
    assert (supervisor.alarm_step, supervisor.alarm_reason) == (3, "wm-nc wrist score 9 > 2")
    assert [(t.step, t.target, t.reason) for t in supervisor.transitions[1:]] == [
        (6, Mode.INTERVENING, "pause engaged after watchdog: policy returned a non-finite value")
    ]
    assert not supervisor.hears("watchdog: x")


@pytest.mark.parametrize(
    ("call", "reason"),
    [
        (lambda: 1 / 0, "raised ZeroDivisionError"),
        (lambda: np.array([1.0, math.nan]), "non-finite"),
    ],
)
def test_the_watchdog_pauses_on_failure_or_nan(call, reason: str) -> None:  # type: ignore[no-untyped-def]
    supervisor = Supervisor("pause")
    assert supervisor.watch(3, "monitor", call) is None
    assert supervisor.mode is Mode.INTERVENING and reason in (supervisor.alarm_reason or "")
    assert supervisor.alarm_reason.startswith("watchdog: monitor")


def test_the_watchdog_passes_good_results_through() -> None:
    supervisor = Supervisor("pause")
    assert supervisor.watch(0, "policy", lambda: np.ones(7)).shape == (7,)
    assert supervisor.mode is Mode.NOMINAL


def test_bad_names_are_clear_errors() -> None:
    with pytest.raises(ValueError, match="unknown intervention 'freeze'; valid: ") as refused:
        Supervisor("freeze")
    valid = set(str(refused.value).split("valid: ")[1].split(", "))  # plug-ins' besides
    assert {"none", "pause", "hold", "retract", "handoff"} <= valid
    with pytest.raises(ValueError, match="unknown operator"):
        make_operator("nobody")


def test_operators_are_swappable() -> None:
    class Constant:
        def __init__(self, target: np.ndarray) -> None:
            self.target, self.started = target, False

        def take_over(self) -> None:
            self.started = True

        def act(self, observation: object) -> np.ndarray:
            return self.target

    register_operator("test-constant")(Constant)
    try:
        operator = make_operator("test-constant", target=np.zeros(7))
        operator.take_over()
        assert operator.started and operator.act(None).shape == (7,)
        with pytest.raises(ValueError, match="duplicate"):
            register_operator("test-constant")(Constant)
    finally:
        OPERATORS.remove("test-constant")
