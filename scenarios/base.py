"""The interfaces of tasks and failure modes, and their registries.

A `Task` builds its objects into a `World`, gives a scripted expert and evaluates success. A
`FailureMode` perturbs the scene, the actuators or the sensors of a running task from its onset.
Both draw every random choice from the world's seeded generator.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from registry import Registry
from scenarios.expert import WaypointExpert
from scenarios.grasp import Grasp
from twin.arm import link_pose
from twin.bullet import pb
from twin.constants import FINGER_LINKS
from twin.world import World


class Task(ABC):
    """A surgical task in the twin. Subclasses document Task description / Randomisations /
    Success conditions in their docstring."""

    name: ClassVar[str]
    instruction: ClassVar[str]
    """The natural-language task string stored with every recorded frame."""
    max_steps: ClassVar[int]
    """Episode limit in control steps (0.1 s each)."""
    surface_height: ClassVar[float]
    """World height (m) of the surface the object lies on."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.object: int = -1
        self.object_link = -1
        """The link of `object` the jaws grasp (-1: its base, for objects without links)."""
        self.grasp: Grasp

    @abstractmethod
    def build(self, rng: np.random.Generator) -> None:
        """Add the task's objects at randomised poses; set `self.object` and `self.grasp`."""

    @abstractmethod
    def expert(self, rng: np.random.Generator) -> WaypointExpert:
        """A scripted expert planned from the current state, with small noise from `rng`."""

    def expert_from_here(self, rng: np.random.Generator) -> WaypointExpert:
        """A scripted expert planned from the state the scene is in now, as an operator taking
        over would plan: with the object held, the rest of the task for the grasp the jaws
        really have; otherwise the whole task from where the object lies. Tasks without a
        held-object plan restart their expert."""
        return self.expert(rng)

    @abstractmethod
    def evaluate(self) -> dict[str, bool]:
        """Named flags: at least `success` and `failed` (= not success), and the task's own."""

    @abstractmethod
    def in_transport(self) -> bool:
        """True while the object is held and carried (lifted, not yet at its goal)."""

    @abstractmethod
    def grasp_point(self) -> tuple[np.ndarray, np.ndarray]:
        """Where the expert grasps the object: a world position `(3,)` and the object's tangent
        there `(3,)` (the jaws close across it)."""

    def goal_offset(self) -> np.ndarray | None:
        """Where the object is relative to where the task wants it put down, `(3,)` m in world
        axes; None for a task without a placement goal."""
        return None

    def attach_object(
        self, body: int, support: int, link: int = -1, fingers_pass: bool = False
    ) -> None:
        """Make `body` (its link `link`) the task's object: graspable by the jaws, which may sink
        into the soft `support` it lies on (finger-support collisions off). With `fingers_pass`
        the fingers pass through every part of `body` too, held or not (a grasp holds it)."""
        psm, c = self.world.psm, self.world.client
        parts = [(support, -1)]
        if fingers_pass:
            links = range(pb.getNumJoints(body, physicsClientId=c)) or [-1]
            parts += [(body, part) for part in links]
        for finger in FINGER_LINKS:
            for other, part in parts:
                pb.setCollisionFilterPair(
                    psm.body, other, psm.link_index[finger], part, 0, physicsClientId=c
                )
        self.object, self.object_link = body, link
        self.grasp = Grasp(psm, body, link)
        self.grasp.fingers_collide = not fingers_pass
        self.world.substep_hooks.append(self.grasp.update)

    def object_touches_scene(self) -> bool:
        """Whether the object touches anything but the arm (the post, the board, the pad)."""
        c, psm = self.world.client, self.world.psm
        contacts = pb.getContactPoints(
            bodyA=self.object, linkIndexA=self.object_link, physicsClientId=c
        )
        return any(contact[2] != psm.body for contact in contacts)

    def object_position(self) -> np.ndarray:
        """World position `(3,)` of the task's object (the origin of its grasped link)."""
        return link_pose(self.world.client, self.object, self.object_link)[:3, 3]


class FailureMode:
    """A failure injected into a running task.

    The onset is drawn at reset from `onset_window` (control steps); the failure fires at the
    first step at or after it at which `ready()` holds, and that step is recorded in `onset`
    (ground truth for time to detection). Failures that act from the start have the window (0, 0).
    The hooks below do nothing unless a subclass overrides them.
    """

    name: ClassVar[str]
    onset_window: ClassVar[tuple[int, int]] = (0, 0)
    recoverable: ClassVar[bool] = True
    """Whether an operator taking over after the alarm can still complete the task (a lost grasp
    can be made again, an offset it sees corrected); not where the object cannot be held or
    reached any more."""
    sensing: ClassVar[bool] = False
    """A failure of what the robot sees, not of what it does: once it has fired the episode is a
    failure whatever the task's outcome, since the robot acts blind (`Scenario.evaluate`)."""

    def __init__(self, task: Task, rng: np.random.Generator) -> None:
        self.task, self.rng = task, rng
        low, high = self.onset_window
        self.planned_onset = int(rng.integers(low, high + 1))
        self.onset: int | None = None
        self.disarmed = False

    def ready(self) -> bool:
        """Whether the failure can fire now (e.g. the object is held)."""
        return True

    def setup(self) -> None:
        """Change the scene after the task is built (before the first step)."""

    def fire(self, step: int) -> None:
        """Called once, at the onset."""

    def actuate(self, step: int, q: np.ndarray, jaw: float) -> tuple[np.ndarray, float]:
        """The joint and jaw targets the arm really executes for the commanded ones."""
        return q, jaw

    def after_step(self, step: int) -> None:
        """Scene effects after each control step from the onset on."""

    def observe(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """What the robot's sensors deliver for the observation the scene gives (images
        `(224, 224, 3)` uint8 and the state `(7,)`); called for every observation."""
        return observation

    def disarm(self) -> None:
        """A failure that has not fired by now never fires (an operator took over first)."""
        if self.onset is None:
            self.disarmed = True

    def tick(self, step: int) -> None:
        """Fire at the onset, then run the per-step effects."""
        ready = not self.disarmed and step >= self.planned_onset
        if self.onset is None and ready and self.ready():
            self.onset = step
            self.fire(step)
        if self.onset is not None:
            self.after_step(step)

    @property
    def active(self) -> bool:
        return self.onset is not None


TASKS: Registry[type[Task]] = Registry("task")
FAILURES: Registry[type[FailureMode]] = Registry("scenario")
"""Failure modes under their qualified names, `task/failure`."""
