"""The twin's hand-off operator, standing in for a surgeon at the console (registered in
`intervene.handoff.OPERATORS`): the task's scripted expert in closed loop.

A surgeon on the master sees the tool and the object and acts on what they see. So the operator
plans from the measured tool and object poses (`Task.expert_from_here`) when it takes over and
again whenever the grasp changes (made, slipped, or released without being asked to); checks the
grasp it made and grasps again when it is shallow or weak; places the object for the grasp it
really holds; grasps again when a grasp it closed on did not hold; and corrects the offsets it
sees between where its tool should be and where it is: each step it measures how far the arm is
from what it sent, and how fast that offset changes, and sends its next target ahead by both
(within the joint limits), so that an actuator fault, which stays on after the hand-off, is
compensated rather than obeyed; while the object it holds touches the scene, what the arm is
pushed off by is a contact, not a fault, and is left alone. A failure that had not fired when it
took over never fires (`FailureMode.disarm`).
"""

from __future__ import annotations

import numpy as np

from intervene.handoff import register_operator
from scenarios import Scenario
from scenarios.expert import WaypointExpert
from scenarios.grasp import CLOSE_BELOW, NOMINAL_GRIP
from twin.constants import CONTROL_PERIOD, JOINT_LOWER, JOINT_UPPER, VELOCITY_LIMITS

WEAK_GRIP = 0.5
"""A grasp holding with less than this share of the nominal grip is made again."""
REGRASPS = 3
"""Grasps made again at most, after the first one the operator makes."""
MAX_DRIFT = 0.02
"""The largest change of the offset per step (rad; m for insertion) the operator extrapolates:
a fault drifting faster than an operator could follow is followed at this rate."""
LET_GO_STEPS = 5
"""Control steps the operator holds the jaw open before planning a grasp again, so that the
object it let go has settled."""
JAW_OPEN = 1.0
OPERATOR_STREAM = 1
"""Mixed into the episode's seed for the operator's own draws (the expert's speeds)."""


@register_operator("scripted_expert")
class ScriptedExpertOperator:
    """The task's scripted expert replanned from what it measures, with its joint commands
    corrected by the offsets it measures (see the module docstring)."""

    sees_images = False
    """It acts on the simulator's measured poses, not on the images."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario

    def take_over(self) -> None:
        scenario = self.scenario
        if scenario.failure is not None:
            scenario.failure.disarm()
        self.rng = np.random.default_rng(np.random.SeedSequence([scenario.seed, OPERATOR_STREAM]))
        self.offset = np.zeros(6)
        """How far the arm was from the last target sent `(6,)`, and its change per step."""
        self.drift = np.zeros(6)
        self.sent: np.ndarray | None = None
        self.reachable = False
        self.intended: np.ndarray | None = None
        self.jaw = float(scenario.task.world.psm.jaw.setpoint_js().position[0])
        grasp = scenario.task.grasp
        self.seen = len(grasp.events) - (1 if grasp.held else 0)  # a grasp held is checked too
        self.regrasps, self.letting_go = 0, 0
        self.expert = self._plan()

    def _plan(self) -> WaypointExpert:
        """The expert from the state measured now."""
        psm = self.scenario.task.world.psm
        expert = self.scenario.task.expert_from_here(self.rng)
        expert.restart(psm.measured_js().position)
        return expert

    def _replan_on_grasp_change(self) -> None:
        grasp = self.scenario.task.grasp
        events = grasp.events[self.seen :]
        self.seen = len(grasp.events)
        if not events:
            return
        last = events[-1]
        if last.kind == "made":
            weak = grasp.grip < WEAK_GRIP * NOMINAL_GRIP
            if weak and self.regrasps < REGRASPS:  # let go, then take it again
                self.regrasps += 1
                self.letting_go = LET_GO_STEPS
                return
            self.expert = self._plan()
        elif last.kind == "slipped" or self.jaw < CLOSE_BELOW:  # lost, not let go on purpose
            self.expert = self._plan()

    def _missed(self) -> bool:
        """The expert closed the jaws and went on, and nothing is held: the grasp missed."""
        closed_on_nothing = self.jaw < CLOSE_BELOW and not self.scenario.task.grasp.held
        return closed_on_nothing and self.expert.phase not in ("close", "approach", "descend")

    def act(self, observation: object) -> np.ndarray:
        """The next 7-D joint target: the expert's, its joints corrected by the offsets
        measured so far."""
        self._replan_on_grasp_change()
        if self._missed() and self.letting_go == 0 and self.regrasps < REGRASPS:
            self.regrasps += 1
            self.letting_go = LET_GO_STEPS
        measured = self.scenario.task.world.psm.measured_js().position
        task = self.scenario.task
        pushed = task.grasp.held and task.object_touches_scene()  # a contact, not a fault
        if pushed:
            self.drift = np.zeros(6)
        elif self.sent is not None and self.reachable:
            offset = measured - self.sent
            change = offset - self.offset
            self.drift = np.clip(change, -MAX_DRIFT, MAX_DRIFT)
            self.offset = offset
        if self.letting_go > 0:
            self.letting_go -= 1
            held = measured if self.intended is None else self.intended
            action = np.append(held, JAW_OPEN)
            if self.letting_go == 0:
                self.expert = self._plan()
        else:
            action = self.expert.action()
        self.intended, self.jaw = action[:6].copy(), float(action[6])
        ahead = self.offset + self.drift  # where the fault will have taken the arm by then
        sent = np.clip(action[:6] - ahead, JOINT_LOWER, JOINT_UPPER)
        # an offset is measured only after a step the arm can make within the period
        previous = measured if self.sent is None else self.sent
        self.reachable = bool(np.all(np.abs(sent - previous) <= VELOCITY_LIMITS * CONTROL_PERIOD))
        self.sent = sent
        return np.append(sent, action[6])
