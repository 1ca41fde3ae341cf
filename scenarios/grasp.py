"""Grasping as physics events: a constraint made when both jaws close on the object, broken when
the grip is lost.

- **Made** when the jaw is commanded closed (below `CLOSE_BELOW`) and both fingers are within
  `TOUCH_DISTANCE` of the object. The object is then fixed to the jaw by a constraint whose
  maximum force is the grip: `NOMINAL_GRIP` scaled by how deep the object sits in the jaws
  (`depth_factor`), by a factor of this grasp (`grip_scale`, a slippage; a new grasp starts again
  from 1) and by one of the object's surface (`surface_grip`, a blood coating; kept).
- While held, collisions between the object and the jaws (the fingers and the clevis they turn
  in, `HOLDING_LINKS`) are off: the constraint carries the load, so the jaws can close fully,
  and an object pushed in the jaws (onto a post's top) does not fight the solver at the clevis.
- **Broken** when the jaw, no longer commanded closed, opens past `OPEN_ABOVE`, or when the
  object has slid more than `SLIP_DISTANCE` from where it was gripped because the grip could not
  carry the load. A new grasp needs the jaw commanded open again first: an object that slipped
  out of closed jaws is not gripped again by them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from twin.arm import PSM, link_pose
from twin.bullet import pb
from twin.constants import FINGER_LINKS

HOLDING_LINKS = (*FINGER_LINKS, "wrist_pitch_link")
"""The instrument's links that do not collide with the object it holds."""

CLOSE_BELOW = 0.25
OPEN_ABOVE = 0.35
TOUCH_DISTANCE = 0.0012
SLIP_DISTANCE = 0.003
NOMINAL_GRIP = 0.4
"""Grip force (N) of a grasp with the object at mid-jaw; the objects weigh 0.02-0.03 N."""
JAW_LENGTH = 0.010
FULL_GRIP_DEPTH = 0.006
"""Objects up to this far from the jaw pivot get the full grip; beyond it the grip falls to zero
at the jaw tips (cubically)."""


def depth_factor(depth: float) -> float:
    """Fraction of the full grip for an object `depth` m from the jaw pivot along the jaws."""
    if depth <= FULL_GRIP_DEPTH:
        return 1.0
    return float(np.clip((JAW_LENGTH - depth) / (JAW_LENGTH - FULL_GRIP_DEPTH), 0.0, 1.0) ** 3)


@dataclass
class GraspEvent:
    """A change of the grasp at control step `step`: `made`, `released` (jaw opened) or
    `slipped` (the grip could not hold the object)."""

    step: int
    kind: str


class Grasp:
    """The grasp of one object by the PSM's jaws (the link `link` of `body`, -1 its base);
    `update(step)` runs after every physics step."""

    def __init__(self, psm: PSM, body: int, link: int = -1) -> None:
        self.psm, self.body, self.link, self.client = psm, body, link, psm.client
        self._fingers = tuple(psm.link_index[name] for name in FINGER_LINKS)
        self._holding = tuple(psm.link_index[name] for name in HOLDING_LINKS)
        self._anchor_link = psm.link_index["tool_tip_link"]
        self.constraint: int | None = None
        self.depth = 0.0
        self.grip_scale = 1.0
        """This grasp's grip factor (a slippage degrades it; a new grasp starts from 1)."""
        self.surface_grip = 1.0
        """The object's surface grip factor (a blood coating), kept across grasps."""
        self.events: list[GraspEvent] = []
        self._tip_from_object = np.eye(4)
        self._armed = True
        """Whether a grasp can be made: the jaw was commanded open since the last one broke."""
        self.fingers_collide = True
        """Whether the fingers collide with the object while it is not held (False: they pass
        through it, e.g. an object they would otherwise be inside of as they open)."""

    @property
    def held(self) -> bool:
        return self.constraint is not None

    @property
    def grasps(self) -> int:
        """How many grasps have been made so far."""
        return sum(e.kind == "made" for e in self.events)

    @property
    def tip_from_object(self) -> np.ndarray:
        """The object's pose in the tool tip's frame (4x4) as held since the grasp was made."""
        return self._tip_from_object.copy()

    @property
    def grip(self) -> float:
        """Current maximum grip force (N), 0 when not held."""
        if not self.held:
            return 0.0
        return NOMINAL_GRIP * depth_factor(self.depth) * self.grip_scale * self.surface_grip

    def update(self, step: int) -> None:
        jaw_setpoint = float(self.psm.jaw.setpoint_js().position[0])
        jaw_measured = float(self.psm.jaw.measured_js().position[0])
        if self.held:
            if jaw_setpoint >= CLOSE_BELOW and jaw_measured > OPEN_ABOVE:
                self._release(step, "released")
            elif self._slip() > SLIP_DISTANCE:
                self._release(step, "slipped")
            else:
                pb.changeConstraint(
                    self.constraint, maxForce=self.grip, physicsClientId=self.client
                )
        elif jaw_setpoint >= CLOSE_BELOW:
            self._armed = True
        elif self._armed and self._touching():
            self._make(step)

    def _touching(self) -> bool:
        return all(
            pb.getClosestPoints(
                self.psm.body,
                self.body,
                TOUCH_DISTANCE,
                linkIndexA=finger,
                linkIndexB=self.link,
                physicsClientId=self.client,
            )
            for finger in self._fingers
        )

    def _object_pose(self) -> np.ndarray:
        return link_pose(self.client, self.body, self.link)

    def _make(self, step: int) -> None:
        tip = link_pose(self.client, self.psm.body, self._anchor_link)
        obj = self._object_pose()
        self._tip_from_object = np.linalg.solve(tip, obj)
        points = [
            p[6]
            for finger in self._fingers
            for p in pb.getClosestPoints(
                self.psm.body,
                self.body,
                TOUCH_DISTANCE,
                linkIndexA=finger,
                linkIndexB=self.link,
                physicsClientId=self.client,
            )
        ]
        contact = np.mean(np.asarray(points), axis=0)
        # Depth along the tool's approach axis (z) from the jaw pivot (the tool tip).
        self.depth = float(np.dot(contact - tip[:3, 3], tip[:3, 2]))
        self.grip_scale = 1.0
        self._attach()
        for link in self._holding:
            pb.setCollisionFilterPair(
                self.psm.body, self.body, link, self.link, 0, physicsClientId=self.client
            )
        self.events.append(GraspEvent(step, "made"))

    def _attach(self) -> None:
        """Fix the object to the tool tip where `_tip_from_object` says, with the grip's force."""
        rel = self._tip_from_object
        quat = Rotation.from_matrix(rel[:3, :3]).as_quat().tolist()  # x, y, z, w
        self.constraint = pb.createConstraint(
            self.psm.body,
            self._anchor_link,
            self.body,
            self.link,
            pb.JOINT_FIXED,
            [0.0, 0.0, 0.0],
            rel[:3, 3].tolist(),
            [0.0, 0.0, 0.0],
            parentFrameOrientation=quat,
            physicsClientId=self.client,
        )
        pb.changeConstraint(self.constraint, maxForce=self.grip, physicsClientId=self.client)

    def reseat(self, tip_from_object: np.ndarray) -> None:
        """Move the held object (a body without links) to `tip_from_object` (4x4, in the tool
        tip's frame) and hold it there: a knock inside the jaws; the grasp stays made."""
        assert self.constraint is not None and self.link == -1
        pb.removeConstraint(self.constraint, physicsClientId=self.client)
        world = link_pose(self.client, self.psm.body, self._anchor_link) @ tip_from_object
        quat = Rotation.from_matrix(world[:3, :3]).as_quat().tolist()
        pb.resetBasePositionAndOrientation(
            self.body, world[:3, 3].tolist(), quat, physicsClientId=self.client
        )
        self._tip_from_object = np.array(tip_from_object, dtype=float)
        self._attach()

    def _slip(self) -> float:
        tip = link_pose(self.client, self.psm.body, self._anchor_link)
        expected = tip @ self._tip_from_object
        return float(np.linalg.norm(self._object_pose()[:3, 3] - expected[:3, 3]))

    def _release(self, step: int, kind: str) -> None:
        assert self.constraint is not None
        pb.removeConstraint(self.constraint, physicsClientId=self.client)
        self.constraint = None
        self._armed = False
        for link in self._holding:
            collide = self.fingers_collide or link not in self._fingers
            pb.setCollisionFilterPair(
                self.psm.body, self.body, link, self.link, int(collide), physicsClientId=self.client
            )
        self.events.append(GraspEvent(step, kind))
