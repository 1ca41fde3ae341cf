"""An example plug-in (docs/plugins.md): the intervention `gentle_handoff` and the operator
`late_surgeon`.

- `gentle_handoff`: brakes along a ruckig trajectory at half the PSM's acceleration and jerk
  limits (a softer, longer stop than `pause`), then hands control to the operator.
- `late_surgeon`: the twin's scripted expert at the console, but one that needs a second to take
  the master controls: it keeps the arm where it is for `REACTION_STEPS` control steps, then
  drives as the built-in `scripted_expert` does.

Compare them with the built-ins on the same alarms (docs/plugins.md):

    twin study online --task needle_pickup --intervene pause,handoff,gentle_handoff \
        --operators scripted_expert,late_surgeon
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from intervene.controllers import Intervention, JointLimits, Pause
from intervene.handoff import register_operator
from intervene.interventions import InterventionKind, MotionSettings, register_intervention
from lab.operators import ScriptedExpertOperator

REACTION_STEPS = 10
"""Control steps (1 s) the late surgeon keeps the arm still after taking over."""
SOFTNESS = 0.5
"""The share of the PSM's acceleration and jerk limits the gentle stop uses."""


def gentle_pause(limits: JointLimits, dt: float, settings: MotionSettings) -> Intervention:
    """A pause within `SOFTNESS` of the acceleration and jerk limits (inside the PSM's own)."""
    soft = replace(limits, acceleration=limits.acceleration * SOFTNESS, jerk=limits.jerk * SOFTNESS)
    return Pause(soft, dt)


register_intervention(InterventionKind("gentle_handoff", gentle_pause, "handed_off", hand_off=True))


@register_operator("late_surgeon")
class LateSurgeon(ScriptedExpertOperator):
    """The scripted expert after a reaction time: the arm held still for `REACTION_STEPS`."""

    def take_over(self) -> None:
        super().take_over()
        self.waited = 0

    def act(self, observation: object) -> np.ndarray:
        if self.waited < REACTION_STEPS:
            self.waited += 1
            psm = self.scenario.task.world.psm
            return np.append(psm.setpoint_js().position, psm.jaw.setpoint_js().position)
        return super().act(observation)
