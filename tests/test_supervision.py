"""The supervision core (`intervene.supervision`) that `twin run` and `twin watch` share: the
verdict queue, the latency watchdog, delivery, engaging the motion and settling, driven by the
twin's clock (physics steps) and by an arm's (100 Hz stamps)."""

from __future__ import annotations

import numpy as np

from intervene.controllers import Pause
from intervene.motion import MotionLog
from intervene.supervision import Supervision
from intervene.supervisor import Mode
from lab.closed_loop.record import PSM_LIMITS
from lab.closed_loop.supervised import physics_steps
from twin.constants import CONTROL_PERIOD, PHYSICS_HZ, SUBSTEPS

LATENCY = 1 / 13.98
ALARM = "wm-nc wrist score 3e+03 > 2e+03"


def physics_clock(supervision: Supervision, steps: int) -> list[tuple[int, int]]:
    """`twin run`'s clock: each control period's physics steps; (scored step, physics step of
    the delivery) of what was delivered."""
    delivered = []
    for step in range(steps):
        start = step * SUBSTEPS
        verdict = supervision.deliver((start + SUBSTEPS - 1) / PHYSICS_HZ)
        if verdict is not None:
            delivered.append((verdict.step, max(physics_steps(verdict.due), start)))
    return delivered


def stamp_clock(supervision: Supervision, seconds: float) -> list[tuple[int, float]]:
    """`twin watch`'s clock: a tick per 10 ms state message; (scored step, stamp)."""
    delivered = []
    for tick in range(round(seconds * 100)):
        now = tick * 0.01
        verdict = supervision.deliver(now)
        if verdict is not None:
            delivered.append((verdict.step, round(now, 2)))
    return delivered


def queued(budget: float | None, latency: float, intervention: str = "pause") -> Supervision:
    """A core with the monitor's alarm on step 5, seen at 0.5 s and `latency` s long."""
    supervision = Supervision(intervention, budget, PSM_LIMITS)
    supervision.verdict(4, 0.4, latency, None)  # no alarm: nothing queued
    supervision.verdict(5, 0.5, latency, ALARM)
    return supervision


def test_both_clocks_deliver_the_alarm_after_its_latency() -> None:
    run = queued(CONTROL_PERIOD, LATENCY)
    assert physics_clock(run, 10) == [(5, physics_steps(0.5 + LATENCY))]
    assert physics_steps(0.5 + LATENCY) == 5 * SUBSTEPS + 18  # 71.5 ms: 18 physics steps on
    watch = queued(CONTROL_PERIOD, LATENCY)
    assert stamp_clock(watch, 1.0) == [(5, 0.58)]  # the first 10 ms stamp after 0.5715 s
    for supervision in (run, watch):
        assert supervision.supervisor.mode is Mode.INTERVENING
        assert supervision.supervisor.alarm_reason == ALARM and not supervision.pending


def test_a_verdict_later_than_the_budget_is_the_watchdogs_alarm_at_the_budgets_end() -> None:
    run, watch = queued(CONTROL_PERIOD, 0.25), queued(CONTROL_PERIOD, 0.25)
    assert physics_clock(run, 10) == [(4, 5 * SUBSTEPS)]  # step 4's, due at 0.4 + 0.1 s
    assert stamp_clock(watch, 1.0) == [(4, 0.5)]
    for supervision in (run, watch):
        reason = supervision.supervisor.alarm_reason or ""
        assert reason == "watchdog: monitor verdict after 250 ms > 100 ms"
    unbudgeted = queued(None, 0.25)
    assert stamp_clock(unbudgeted, 1.0) == [(5, 0.75)]  # no budget: the alarm, late


def test_under_none_the_alarm_is_recorded_and_a_later_watchdog_alarm_pauses() -> None:
    supervision = queued(CONTROL_PERIOD, LATENCY, "none")
    assert stamp_clock(supervision, 1.0) == [(5, 0.58)]
    assert supervision.supervisor.mode is Mode.ALARM  # the policy keeps control
    supervision.verdict(8, 0.8, LATENCY, ALARM)  # heard by nobody now
    supervision.alarm(9, 0.9, "watchdog: the camera images have not changed")
    assert supervision.deliver(0.95) is not None and not supervision.pending
    assert supervision.supervisor.mode is Mode.INTERVENING
    motion = supervision.engage(1.0 / PHYSICS_HZ)
    assert isinstance(motion.controller, Pause) and motion.name == "pause"


def test_the_fallback_from_a_failed_operator_is_the_guarded_pause() -> None:
    supervision = queued(CONTROL_PERIOD, LATENCY, "handoff")
    fallback = supervision.fallback(1.0 / PHYSICS_HZ)
    assert isinstance(fallback.controller, Pause) and fallback.name == "pause"
    assert fallback.limits is PSM_LIMITS


def log_of(speed: float) -> MotionLog:
    """A control period's log of every joint at `speed`."""
    log = MotionLog(PHYSICS_HZ)
    for _ in range(SUBSTEPS):
        log.tip.append(np.zeros(3))
        log.position.append(np.zeros(6))
        log.velocity.append(np.full(6, speed))
    return log


def test_the_final_state_comes_once_the_arm_rests_or_the_wait_is_over() -> None:
    supervision = queued(CONTROL_PERIOD, LATENCY)
    physics_clock(supervision, 10)
    moving = log_of(0.1)
    assert not supervision.settle(moving, 7, 0.7)
    assert not supervision.settle(moving, 16, 1.6)  # 0.9 s since the motion ended
    assert supervision.supervisor.mode is Mode.INTERVENING
    assert supervision.settle(moving, 17, 1.7)  # 1 s: the final state although it moves
    assert supervision.supervisor.mode is Mode.PAUSED
    resting = log_of(0.0)
    early = queued(CONTROL_PERIOD, LATENCY)
    stamp_clock(early, 1.0)
    assert early.settle(resting, 6, 0.6)  # at rest: at once
