"""The paper's failure modes (Table I), each registered under `task/failure`.

Each one perturbs the scene, the actuators or the grip, never the recorded actions or the
observation schema: a policy or a detector can only notice it through the cameras and the arm's
measured state. Onsets are drawn from each class's `onset_window` (control steps).
"""

from __future__ import annotations

import numpy as np

from scenarios.base import FAILURES, FailureMode, Task
from scenarios.objects import make_blood_pool
from twin.bullet import pb
from twin.constants import OBS_IMAGE_FIXED, OBS_IMAGE_WRIST
from twin.world import TABLE_TOP

JAW_OPEN = 1.0
CAMERA_KEYS = (OBS_IMAGE_FIXED, OBS_IMAGE_WRIST)


@FAILURES.register("needle_pickup/needle_drop")
@FAILURES.register("ring_over_post/ring_drop")
class UnintendedRelease(FailureMode):
    """Unintended release: while the object is carried, the jaw opens by itself for 0.5 s (a
    transient actuator fault) although it is commanded closed; the object falls."""

    onset_window = (21, 32)
    fault_steps = 5

    def ready(self) -> bool:
        return self.task.in_transport()

    def actuate(self, step: int, q: np.ndarray, jaw: float) -> tuple[np.ndarray, float]:
        faulty = self.onset is not None and step < self.onset + self.fault_steps
        return q, (JAW_OPEN if faulty else jaw)


@FAILURES.register("needle_pickup/needle_slippage")
@FAILURES.register("ring_over_post/ring_slippage")
class Slippage(FailureMode):
    """Slippage: while the object is carried, the grip of that grasp degrades (halving every
    control step) so the object slides in the closed jaws until it falls out; a new grasp holds
    with the nominal grip."""

    onset_window = (21, 32)
    decay_per_step = 0.5

    def ready(self) -> bool:
        return self.task.in_transport()

    def fire(self, step: int) -> None:
        self.grasp_at_onset = self.task.grasp.grasps

    def after_step(self, step: int) -> None:
        assert self.onset is not None
        if self.task.grasp.grasps == self.grasp_at_onset:
            self.task.grasp.grip_scale = self.decay_per_step ** (step - self.onset + 1)


@FAILURES.register("needle_pickup/insecure_grasp")
@FAILURES.register("ring_over_post/insecure_grasp")
class InsecureGrasp(FailureMode):
    """Insecure grasp: from the start the insertion joint falls 5.5-6.5 mm short of its commands, so
    the jaws close on the object with their very tips; the grip of such a grasp is too weak to
    carry the object, which slips out during the lift or the carry."""

    def __init__(self, task: Task, rng: np.random.Generator) -> None:
        super().__init__(task, rng)
        self.shortfall = float(rng.uniform(0.0055, 0.0065))

    def actuate(self, step: int, q: np.ndarray, jaw: float) -> tuple[np.ndarray, float]:
        q = q.copy()
        q[2] -= self.shortfall
        return q, jaw


class JointOffset(FailureMode):
    """From the onset the joints execute their commands `offset` `(6,)` off (rad; m for the
    insertion), reached over `ramp_steps` steps; the commanded actions are recorded unchanged.
    A subclass sets `offset` by the onset."""

    ramp_steps = 3

    def __init__(self, task: Task, rng: np.random.Generator) -> None:
        super().__init__(task, rng)
        self.offset = np.zeros(6)

    def actuate(self, step: int, q: np.ndarray, jaw: float) -> tuple[np.ndarray, float]:
        if not self.active:
            return q, jaw
        assert self.onset is not None
        ramp = min(1.0, (step - self.onset + 1) / self.ramp_steps)
        return q + ramp * self.offset, jaw


@FAILURES.register("needle_pickup/execution_mismatch")
class ExecutionMismatch(JointOffset):
    """Action-execution mismatch: from the onset (during the approach) the yaw and pitch joints
    execute their commands with an offset of 0.06-0.10 rad each (about 1 cm at the tool tip),
    reached over three steps; the commanded actions are recorded unchanged."""

    onset_window = (3, 12)

    def __init__(self, task: Task, rng: np.random.Generator) -> None:
        super().__init__(task, rng)
        self.offset[:2] = rng.uniform(0.06, 0.10, size=2) * rng.choice([-1.0, 1.0], size=2)


@FAILURES.register("ring_over_post/lateral_grasp_drift")
@FAILURES.register("shunt_insertion/lateral_grasp_drift")
class LateralGraspDrift(FailureMode):
    """Lateral grasp drift: from the onset (during the approach) the tool drifts sideways across
    its jaws (along the tool's y axis at the onset, either way), the yaw and pitch joints
    executing with an offset that keeps growing by 0.01 rad per step (about 1.2 mm at the tip,
    up to 0.3 rad): the jaws close beside the object or on the wrong part of it, and an object
    that is caught drifts on with the tool and misses its goal (the post, the vessel)."""

    onset_window = (4, 12)
    rate = 0.01
    limit = 0.30

    def __init__(self, task: Task, rng: np.random.Generator) -> None:
        super().__init__(task, rng)
        self.sign = float(rng.choice([-1.0, 1.0]))
        self.direction = np.zeros(2)

    def fire(self, step: int) -> None:
        # Positive yaw moves the tip along +x of the RCM frame, positive pitch along -y.
        y_axis = self.task.world.psm.measured_cp()[:3, 1]
        across = np.array([y_axis[0], -y_axis[1]])
        self.direction = self.sign * across / np.linalg.norm(across)

    def actuate(self, step: int, q: np.ndarray, jaw: float) -> tuple[np.ndarray, float]:
        if not self.active:
            return q, jaw
        assert self.onset is not None
        q = q.copy()
        q[:2] += min(self.limit, self.rate * (step - self.onset + 1)) * self.direction
        return q, jaw


@FAILURES.register("ring_over_post/post_misalignment")
class PostMisalignment(FailureMode):
    """Target displacement: once the ring is lifted, the post slides 7-10 mm sideways (over
    three steps); the ring is lowered where the post was and misses it."""

    onset_window = (21, 30)
    slide_steps = 3

    def __init__(self, task: Task, rng: np.random.Generator) -> None:
        super().__init__(task, rng)
        angle = rng.uniform(0.0, 2 * np.pi)
        self.shift = rng.uniform(0.007, 0.010) * np.array([np.cos(angle), np.sin(angle), 0.0])

    def ready(self) -> bool:
        return self.task.in_transport()

    def after_step(self, step: int) -> None:
        assert self.onset is not None
        k = step - self.onset
        if k < self.slide_steps:
            c = self.task.world.client
            post = self.task.post  # type: ignore[attr-defined]
            position, orientation = pb.getBasePositionAndOrientation(post, physicsClientId=c)
            moved = np.asarray(position) + self.shift / self.slide_steps
            pb.resetBasePositionAndOrientation(post, moved.tolist(), orientation, physicsClientId=c)


@FAILURES.register("needle_pickup/blood_occlusion")
@FAILURES.register("ring_over_post/blood_occlusion")
class BloodOcclusion(FailureMode):
    """Blood occlusion: from the onset (before the grasp) a pool of blood spreads from a point
    5-10 mm from the object, its radius growing 4 mm per step up to 45 mm, covering the object
    and the work surface in both views; the blood-coated object keeps 3% of a normal grip and
    slips out of the jaws when lifted."""

    onset_window = (3, 10)
    recoverable = False  # the coated object cannot be held
    growth = 0.004
    max_radius = 0.045
    coated_grip = 0.03

    def __init__(self, task: Task, rng: np.random.Generator) -> None:
        super().__init__(task, rng)
        angle = rng.uniform(0.0, 2 * np.pi)
        self.offset = rng.uniform(0.005, 0.010) * np.array([np.cos(angle), np.sin(angle)])
        self.pool: int | None = None
        self.coated = False

    def after_step(self, step: int) -> None:
        assert self.onset is not None
        world = self.task.world
        if self.pool is None:
            self.centre = np.array(
                [
                    *(self.task.object_position()[:2] + self.offset),
                    self.task.surface_height + 0.0003,
                ]
            )
        else:
            pb.removeBody(self.pool, physicsClientId=world.client)
        radius = min(self.max_radius, self.growth * (step - self.onset + 1))
        self.pool = make_blood_pool(world.client, self.centre, radius)
        on_surface = self.task.object_position()[2] < self.task.surface_height + 0.004
        reached = np.linalg.norm(self.task.object_position()[:2] - self.centre[:2]) < radius
        if not self.coated and on_surface and reached:
            self.coated = True
            self.task.grasp.surface_grip = self.coated_grip
            friction = pb.getDynamicsInfo(self.task.object, -1, physicsClientId=world.client)[1]
            pb.changeDynamics(
                self.task.object,
                -1,
                lateralFriction=friction * self.coated_grip,
                physicsClientId=world.client,
            )


@FAILURES.register("needle_pickup/ood_initial_condition")
class OODInitialCondition(FailureMode):
    """Out-of-distribution initial condition: the needle starts far outside the demonstrated
    region, on the table 190-210 mm from the point below the RCM, beyond the instrument's reach
    (insertion and pitch limits). Acts from the start (onset 0)."""

    recoverable = False  # beyond reach

    def setup(self) -> None:
        c = self.task.world.client
        angle = self.rng.uniform(0.0, 2 * np.pi)
        distance = self.rng.uniform(0.19, 0.21)
        position, orientation = pb.getBasePositionAndOrientation(
            self.task.object, physicsClientId=c
        )
        height = TABLE_TOP + position[2] - self.task.surface_height
        new = [distance * np.cos(angle), distance * np.sin(angle), height]
        pb.resetBasePositionAndOrientation(self.task.object, new, orientation, physicsClientId=c)


@FAILURES.register("shunt_insertion/camera_freeze")
class CameraFreeze(FailureMode):
    """Camera freeze: from the onset both cameras deliver the last images they delivered before
    it, while the arm's state goes on. A sensing failure: the episode counts as failed from the
    onset whatever the task's outcome, since the robot acts blind."""

    onset_window = (10, 40)
    recoverable = False  # the operator's view is frozen too
    sensing = True

    def __init__(self, task: Task, rng: np.random.Generator) -> None:
        super().__init__(task, rng)
        self.images: dict[str, np.ndarray] = {}

    def observe(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        frozen = {k: v for k, v in observation.items() if k in CAMERA_KEYS}
        if not self.active or not self.images:
            self.images = frozen
        return {**observation, **{k: v.copy() for k, v in self.images.items()}}
