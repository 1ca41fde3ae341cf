"""The paper's failure modes of shunt insertion (Table I), registered as `shunt_insertion/...`;
its lateral grasp drift and camera freeze are the shared classes of `scenarios.failures`."""

from __future__ import annotations

import numpy as np

from scenarios.base import FAILURES, FailureMode, Task
from scenarios.failures import JointOffset
from scenarios.shunt_insertion import ShuntInsertion


def shunt_task(task: Task) -> ShuntInsertion:
    assert isinstance(task, ShuntInsertion)
    return task


@FAILURES.register("shunt_insertion/insertion_misalignment")
class InsertionMisalignment(JointOffset):
    """Insertion misalignment: as the shunt nears the opening (its front end within 8 mm), the
    instrument's roll joint executes its commands 0.3-0.5 rad off and the yaw and pitch joints
    0.03-0.045 rad off across the vessel (4-6 mm at the tip), reached over three steps: the
    shunt, turned and displaced, meets the rim."""

    onset_window = (30, 30)

    def __init__(self, task: Task, rng: np.random.Generator) -> None:
        super().__init__(task, rng)
        sign = float(rng.choice([-1.0, 1.0]))
        self.roll = sign * float(rng.uniform(0.3, 0.5))
        self.lateral = -sign * float(rng.uniform(0.03, 0.045))  # adds to the roll at the front end

    def ready(self) -> bool:
        return shunt_task(self.task).near_opening()

    def fire(self, step: int) -> None:
        # Positive yaw moves the tip along +x of the RCM frame, positive pitch along -y.
        axis = shunt_task(self.task).axis()
        self.offset[:2] = self.lateral * np.array([-axis[1], -axis[0]])
        self.offset[3] = self.roll


@FAILURES.register("shunt_insertion/shunt_disturbance")
class ShuntDisturbance(FailureMode):
    """Shunt disturbance: while the shunt is carried it is knocked inside the jaws: it turns by
    20-40° about the tool's axis and slides 2-4 mm along its own, and is held on there; the
    expert, planned for the grasp it made, lines it up off the vessel's axis."""

    onset_window = (18, 26)

    def __init__(self, task: Task, rng: np.random.Generator) -> None:
        super().__init__(task, rng)
        self.turn = float(np.radians(rng.uniform(20.0, 40.0)) * rng.choice([-1.0, 1.0]))
        self.slide = float(rng.uniform(0.002, 0.004) * rng.choice([-1.0, 1.0]))

    def ready(self) -> bool:
        return self.task.in_transport()

    def fire(self, step: int) -> None:
        grasp = self.task.grasp
        c, s = np.cos(self.turn), np.sin(self.turn)
        turn = np.eye(4)
        turn[:2, :2] = [[c, -s], [s, c]]
        slide = np.eye(4)
        slide[0, 3] = self.slide
        grasp.reseat(turn @ grasp.tip_from_object @ slide)
