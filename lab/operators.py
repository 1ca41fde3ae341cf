"""The twin's hand-off operator: the task's scripted expert restarted from the current state,
standing in for a surgeon at the console (registered in `intervene.handoff.OPERATORS`)."""

from __future__ import annotations

import numpy as np

from intervene.handoff import register_operator
from scenarios import Scenario


@register_operator("scripted_expert")
class ScriptedExpertOperator:
    """Replans the task's expert from where the arm and the object are now: it re-grasps an
    object that was lost, and carries on from the lift with one that is still held."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario

    def take_over(self) -> None:
        task = self.scenario.task
        rng = np.random.default_rng(np.random.SeedSequence([self.scenario.seed, 1]))
        self.expert = task.expert(rng)
        if task.grasp.held:
            names = [w.name for w in self.expert.waypoints]
            self.expert.index = names.index("close") + 1

    def act(self, observation: object) -> np.ndarray:
        return self.expert.action()
