"""Hand-off in the twin: after a pause the closed-loop operator completes the task, for every
failure mode declared recoverable; a failure that has not fired by the hand-off never fires."""

from __future__ import annotations

import numpy as np
import pytest

from intervene.controllers import Pause
from intervene.handoff import make_operator
from lab.closed_loop.record import PSM_LIMITS
from lab.closed_loop.supervised import InterventionTick
from lab.defaults import HANDOFF_EXTRA_STEPS
from scenarios import FAILURES, Scenario
from twin.constants import PHYSICS_HZ, VELOCITY_LIMITS

RECOVERABLE = [name for name in FAILURES.names() if FAILURES.get(name).recoverable]
SEEDS = {"ring_over_post/post_misalignment": 2}
"""One seed per mode; the expert's own run of it fails with the failure, the default seed 0 too."""


def pause_and_hand_off(scenario: Scenario) -> list[float]:
    """Pause the arm (the largest setpoint speed fraction of every physics step returned), then
    let the operator drive to the hand-off's step limit."""
    psm = scenario.world.psm
    tick = InterventionTick(psm, Pause(PSM_LIMITS, 1.0 / PHYSICS_HZ))
    speeds: list[float] = []
    scenario.world.substep_hooks.append(
        lambda _step: speeds.append(
            float(np.max(np.abs(psm.setpoint_js().velocity) / VELOCITY_LIMITS))
        )
    )
    while not tick.done:
        scenario.step_supervised(tick)
    operator = make_operator("scripted_expert", scenario=scenario)
    operator.take_over()
    while scenario.steps < scenario.task.max_steps + HANDOFF_EXTRA_STEPS:
        scenario.step(operator.act(None))
    return speeds


def test_what_an_operator_cannot_recover_is_declared() -> None:
    lost = sorted(name for name in FAILURES.names() if not FAILURES.get(name).recoverable)
    assert lost == [
        "needle_pickup/blood_occlusion",  # the coated object cannot be held
        "needle_pickup/ood_initial_condition",  # beyond reach
        "ring_over_post/blood_occlusion",
        "shunt_insertion/camera_freeze",  # the operator's view is frozen too
        "tissue_retraction/fixed_tissue_target",  # the tissue does not move
        "tissue_retraction/needle_intrusion",  # the needle pins the flap
    ]


@pytest.mark.parametrize("name", RECOVERABLE)
def test_the_operator_recovers_a_recoverable_failure_from_a_paused_arm(name: str) -> None:
    scenario = Scenario(name)
    scenario.reset(SEEDS.get(name, 0))
    assert scenario.failure is not None
    while scenario.failure.onset is None or scenario.steps < scenario.failure.onset + 3:
        scenario.step(scenario.expert_action())  # the alarm comes a little after the onset
    speeds = pause_and_hand_off(scenario)
    assert max(speeds) <= 1.0 + 1e-6
    assert scenario.evaluate()["success"], scenario.task.grasp.events
    scenario.close()


def test_a_failure_that_has_not_fired_by_the_hand_off_never_fires() -> None:
    scenario = Scenario("ring_over_post/ring_drop")
    scenario.reset(0)
    assert scenario.failure is not None
    for _ in range(5):  # long before the ring is carried
        scenario.step(scenario.expert_action())
    pause_and_hand_off(scenario)
    assert scenario.failure.onset is None and scenario.failure.disarmed
    assert scenario.evaluate()["success"]
    scenario.close()
