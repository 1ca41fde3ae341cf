"""Hand-off in the twin: after a pause the scripted-expert operator completes the task."""

from __future__ import annotations

import numpy as np
import pytest

from intervene.controllers import Pause
from intervene.handoff import make_operator
from lab.defaults import HANDOFF_EXTRA_STEPS
from lab.run.supervised import PSM_LIMITS, InterventionTick
from scenarios import Scenario
from twin.constants import PHYSICS_HZ


@pytest.mark.parametrize(
    ("name", "seed"), [("needle_pickup/needle_drop", 2), ("ring_over_post/ring_drop", 1)]
)
def test_the_operator_recovers_a_dropped_object_from_a_paused_arm(name: str, seed: int) -> None:
    scenario = Scenario(name)
    scenario.reset(seed)
    while not any(e.kind == "released" for e in scenario.task.grasp.events):
        scenario.step(scenario.expert_action())
    for _ in range(3):  # the drop is noticed a little later
        scenario.step(scenario.expert_action())
    setpoints: list = []
    tick = InterventionTick(scenario.world.psm, Pause(PSM_LIMITS, 1.0 / PHYSICS_HZ), setpoints)
    while not tick.done:
        scenario.step_supervised(tick)
    assert np.all(
        np.abs(np.array([s.velocity for s in setpoints])) <= PSM_LIMITS.velocity * (1 + 1e-6)
    )
    assert np.allclose(scenario.world.psm.measured_js().velocity, 0.0, atol=1e-3)
    operator = make_operator("scripted_expert", scenario=scenario)
    operator.take_over()
    while scenario.steps < scenario.task.max_steps + HANDOFF_EXTRA_STEPS:
        scenario.step(operator.act(scenario.observe()))
    assert scenario.evaluate()["success"]
    scenario.close()
