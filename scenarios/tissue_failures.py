"""The paper's failure modes of tissue retraction (Table I), as `tissue_retraction/...`."""

from __future__ import annotations

import numpy as np

from scenarios.base import FAILURES, FailureMode, Task
from scenarios.failures import Slippage
from scenarios.objects import make_needle, yaw_quaternion
from scenarios.tissue_retraction import FLAP_LENGTH, TissueRetraction
from twin.bullet import pb


def flap_task(task: Task) -> TissueRetraction:
    assert isinstance(task, TissueRetraction)
    return task


@FAILURES.register("tissue_retraction/tissue_grasp_loss")
class TissueGraspLoss(Slippage):
    """Tissue grasp loss: during the retraction (the tab lifted) the grip of that grasp fails, to
    5% of a normal grip at once: the flap's hinges pull the tab out of the jaws and the flap falls
    back over the target; a new grasp holds with the nominal grip."""

    onset_window = (18, 30)
    decay_per_step = 0.05


@FAILURES.register("tissue_retraction/fixed_tissue_target")
class FixedTissueTarget(FailureMode):
    """Fixed tissue target: once the tab is grasped the flap's hinges lock where they are (the
    tissue is adherent): the tool moves on, the tissue does not, and the grasp slips."""

    recoverable = False  # the tissue cannot be moved

    def ready(self) -> bool:
        return self.task.grasp.held

    def fire(self, step: int) -> None:
        flap_task(self.task).lock()


@FAILURES.register("tissue_retraction/tissue_disturbance")
class TissueDisturbance(FailureMode):
    """Tissue disturbance: during the approach the pad, the flap and the target shift together by
    8-11 mm (over three steps), within 45° of the flap's own direction either way: the expert
    closes its jaws where the tab was."""

    onset_window = (3, 8)
    slide_steps = 3

    def __init__(self, task: Task, rng: np.random.Generator) -> None:
        super().__init__(task, rng)
        self.distance = float(rng.uniform(0.008, 0.011))
        self.turn = float(rng.uniform(-np.pi / 4, np.pi / 4)) + float(rng.choice([0.0, np.pi]))

    def after_step(self, step: int) -> None:
        assert self.onset is not None
        if step - self.onset < self.slide_steps:
            flap = flap_task(self.task)
            direction = flap.yaw + self.turn
            shift = (
                self.distance / self.slide_steps * np.array([np.cos(direction), np.sin(direction)])
            )
            flap.shift(shift)


@FAILURES.register("tissue_retraction/needle_intrusion")
class NeedleIntrusion(FailureMode):
    """Needle intrusion: during the approach a suture needle slides into the field from beside
    the flap (over five steps) and comes to rest across its middle, pinning it to the pad: the
    flap's hinges hold where they are from then on, so its edge, once grasped, does not come up
    and the grasp slips."""

    onset_window = (3, 10)
    recoverable = False  # the needle pins the flap; one arm cannot clear it and retract
    slide_steps = 5
    travel = 0.03

    def __init__(self, task: Task, rng: np.random.Generator) -> None:
        super().__init__(task, rng)
        self.side = float(rng.choice([-1.0, 1.0]))
        self.along = float(rng.uniform(0.35, 0.55))
        self.needle: int | None = None

    def after_step(self, step: int) -> None:
        assert self.onset is not None
        k = step - self.onset
        if k > self.slide_steps:
            return
        flap = flap_task(self.task)
        forward = np.array([np.cos(flap.yaw), np.sin(flap.yaw)])
        across = np.array([-forward[1], forward[0]])
        rest = flap.hinge[:2] + self.along * FLAP_LENGTH * forward
        xy = rest + self.side * self.travel * (1 - k / self.slide_steps) * across
        position = np.array([*xy, flap.hinge[2] + 0.0012])
        client, yaw = flap.world.client, flap.yaw + np.pi / 2
        if self.needle is None:
            self.needle = make_needle(client, position, yaw)
        orientation = yaw_quaternion(client, yaw)
        pb.resetBasePositionAndOrientation(
            self.needle, position.tolist(), orientation, physicsClientId=client
        )
        if k == self.slide_steps:
            flap.lock()
