"""The guard on an intervention's controller (`intervene.guard`): a controller that raises,
returns NaN or commands beyond the PSM's limits is replaced by the built-in pause from its last
good setpoint, which brings the arm to rest within every limit; the built-ins pass untouched. In a
run the fault is in `metrics.json` and the online study's table counts it."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from intervene.controllers import Hold, JointSample, Pause, Retract
from intervene.guard import GuardedIntervention, guarded
from intervene.interventions import (
    INTERVENTIONS,
    InterventionKind,
    MotionSettings,
    register_intervention,
)
from lab.closed_loop.record import PSM_LIMITS
from lab.studies.online_tables import summary_row
from twin.constants import PHYSICS_HZ

DT = 1.0 / PHYSICS_HZ


class Faulty:
    """A pause that goes wrong at tick `at`: it raises, returns NaN, speeds past the velocity
    limit, or stops braking at once (an acceleration within its limit, a jerk beyond)."""

    name = "faulty"

    def __init__(self, fault: str, at: int = 20) -> None:
        self.pause, self.fault, self.at, self.ticks = Pause(PSM_LIMITS, DT), fault, at, 0

    def step(self, state: JointSample) -> tuple[JointSample, bool]:
        self.ticks += 1
        sample, done = self.pause.step(state)
        if self.ticks < self.at:
            return sample, done
        if self.fault == "raises":
            raise RuntimeError("injected intervention fault")
        if self.fault == "nan":
            return JointSample(
                sample.position * math.nan, sample.velocity, sample.acceleration
            ), done
        if self.fault == "speed":
            return JointSample(
                sample.position, PSM_LIMITS.velocity * 1.5, sample.acceleration
            ), done
        coast = state.position + state.velocity * DT  # the braking stops at once: a jerk
        return JointSample(coast, state.velocity, np.zeros(6)), done


def moving_start(rng: np.random.Generator) -> JointSample:
    low, high = PSM_LIMITS.lower, PSM_LIMITS.upper
    position = low + (high - low) * rng.uniform(0.3, 0.7, size=6)
    velocity = PSM_LIMITS.velocity * rng.uniform(-0.5, 0.5, size=6)
    return JointSample(position, velocity, np.zeros(6))


def drive(motion: GuardedIntervention, start: JointSample, ticks: int = 2000) -> list[JointSample]:
    samples, sample = [start], start
    for _ in range(ticks):
        sample, done = motion.step(sample)
        samples.append(sample)
        if done:
            break
    return samples


def within_limits(samples: list[JointSample], jerk: bool = True) -> bool:
    position = np.array([s.position for s in samples])
    velocity = np.array([s.velocity for s in samples])
    slack = 1 + 1e-6
    ok = bool(
        np.all(position >= PSM_LIMITS.lower - 1e-6) and np.all(position <= PSM_LIMITS.upper + 1e-6)
    )
    ok &= bool(np.all(np.abs(velocity) <= PSM_LIMITS.velocity * slack))
    if jerk:
        acceleration = np.diff(velocity, axis=0) / DT
        ok &= bool(np.all(np.abs(acceleration) <= PSM_LIMITS.acceleration * slack))
        ok &= bool(np.all(np.abs(np.diff(acceleration, axis=0)) / DT <= PSM_LIMITS.jerk * slack))
    return ok


@pytest.mark.parametrize("name", ["pause", "retract"])
def test_the_built_in_motions_pass_the_guard_untouched(name: str) -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        start = moving_start(rng)
        motion = guarded(INTERVENTIONS[name], PSM_LIMITS, DT, MotionSettings())
        alone = Pause(PSM_LIMITS, DT) if name == "pause" else Retract(PSM_LIMITS, DT)
        samples, bare = drive(motion, start), [start]
        for _ in range(len(samples) - 1):
            bare.append(alone.step(bare[-1])[0])
        assert motion.fault is None
        assert all(
            np.array_equal(a.position, b.position) for a, b in zip(samples, bare, strict=True)
        )


def test_hold_is_not_jerk_limited_and_passes() -> None:
    motion = GuardedIntervention(Hold(PSM_LIMITS, DT), PSM_LIMITS, DT, jerk_limited=False)
    drive(motion, moving_start(np.random.default_rng(1)))
    assert motion.fault is None


@pytest.mark.parametrize(
    ("fault", "says"),
    [
        ("raises", "raised RuntimeError: injected intervention fault"),
        ("nan", "non-finite"),
        ("speed", "velocity beyond the limits"),
        ("jerk", "jerk beyond the limits"),
    ],
)
def test_a_faulty_controller_is_paused_from_its_last_good_setpoint(fault: str, says: str) -> None:
    motion = GuardedIntervention(Faulty(fault), PSM_LIMITS, DT, jerk_limited=True)
    samples = drive(motion, moving_start(np.random.default_rng(2)))
    assert motion.fault is not None and says in motion.fault, motion.fault
    assert "paused from its last good setpoint" in motion.fault
    assert np.all(samples[-1].velocity == 0)  # at rest
    assert within_limits(samples)


def test_a_motion_that_cannot_be_built_pauses_at_once() -> None:
    def broken(limits, dt, settings):  # type: ignore[no-untyped-def]
        raise ValueError("no such motion")

    kind = InterventionKind("broken_motion", broken, "paused")
    motion = guarded(kind, PSM_LIMITS, DT, MotionSettings())
    samples = drive(motion, moving_start(np.random.default_rng(3)))
    assert (
        motion.fault is not None and "raised ValueError: no such motion when built" in motion.fault
    )
    assert within_limits(samples)


@pytest.fixture
def monitored(tmp_path: Path, tiny_monitored: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A copy of the tiny monitored folder, the working directory."""
    shutil.copytree(tiny_monitored, tmp_path, dirs_exist_ok=True)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_a_run_under_a_faulty_plugin_intervention_says_so(
    monitored: Path,
) -> None:
    from lab.closed_loop.config import RunConfig, build_parts
    from lab.closed_loop.supervised import run_episode

    if "faulty_stop" not in INTERVENTIONS:
        register_intervention(
            InterventionKind("faulty_stop", lambda limits, dt, s: Faulty("raises", 10), "paused")
        )
    config = RunConfig(
        "needle_pickup/needle_drop",
        seed=3,
        intervene="faulty_stop",
        policy="expert",
        encoder="dinov2_tiny",
        threshold="episode",
    )
    metrics = run_episode(config, build_parts(config), monitored / "run")
    assert metrics["alarm_step"] is not None and metrics["final_mode"] == "paused"
    assert "intervention faulty_stop raised RuntimeError" in metrics["intervention_fault"]
    stop = metrics["stop"]
    assert stop["rest_s"] is not None and stop["commanded_within_limits"]
    row = summary_row("faulty_stop", "needle_drop", [metrics], None)
    assert row["intervention faults (paused by the supervisor)"] == "1/1"
    # a built-in's is None: the golden runs (tests/golden/run_*.metrics.json)


def test_a_failing_operator_is_paused_and_named(
    monitored: Path,
) -> None:
    from intervene.handoff import OPERATORS, register_operator
    from lab.closed_loop.config import RunConfig, build_parts
    from lab.closed_loop.supervised import run_episode
    from lab.operators import ScriptedExpertOperator

    if "failing_surgeon" not in OPERATORS:

        @register_operator("failing_surgeon")
        class FailingSurgeon(ScriptedExpertOperator):
            """The scripted expert, returning NaN from its fourth command on."""

            calls = 0

            def act(self, observation: object) -> np.ndarray:
                self.calls += 1
                action = super().act(observation)
                return action if self.calls < 4 else action * math.nan

    config = RunConfig(
        "needle_pickup/needle_drop",
        seed=3,
        intervene="handoff",
        operator="failing_surgeon",
        policy="expert",
        encoder="dinov2_tiny",
        threshold="episode",
    )
    metrics = run_episode(config, build_parts(config), monitored / "run")
    assert metrics["final_mode"] == "handed_off"
    assert "operator failing_surgeon returned [" in metrics["intervention_fault"]
    assert "not 7 finite values: paused" in metrics["intervention_fault"]
