"""Scripted experts: a list of Cartesian waypoints for the tool tip, followed at bounded speed.

An expert commands joint targets through the arm's inverse kinematics, one 7-D action per control
step (6 joints + jaw). It plans from the poses it perceived when it (re)started and follows its
own commanded pose, not the measured one: an arm that executes something else than commanded, or
an object that moves after planning, makes it fail, as it would make a scripted demonstration fail.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation, Slerp

from twin.arm import PSM
from twin.constants import CONTROL_PERIOD
from twin.kinematics import IKError


@dataclass(frozen=True)
class Waypoint:
    """Go to `pose` (tool tip, world frame, 4x4) at `speed` m/s with the jaw at `jaw` rad, then
    wait `dwell` control steps. `name` is the phase it belongs to."""

    name: str
    pose: np.ndarray
    jaw: float
    speed: float
    dwell: int = 0
    guarded: bool = False
    """Descending towards `pose`, stop at the first touch (`WaypointExpert`'s `touching`)."""


IK_ITERATIONS = 30
"""Enough from the previous step's solution (a few mm away); an unreachable pose fails fast."""
ANGULAR_SPEED = 1.5
"""rad/s of the tool's orientation change between waypoints."""
BACK_OFF = 0.002
"""After a touch the expert goes no lower than this (m) above where it touched."""


def top_down_grasp_rotation(tangent: np.ndarray, reference_x: np.ndarray) -> np.ndarray:
    """Tool orientation (3x3, world) pointing straight down with the jaws closing across
    `tangent` (the object's local direction, horizontal). Of the two such orientations, the one
    whose x axis is closer to `reference_x` (to keep the roll small)."""
    z = np.array([0.0, 0.0, -1.0])
    t = np.array([tangent[0], tangent[1], 0.0])
    t /= np.linalg.norm(t)
    y = np.array([-t[1], t[0], 0.0])  # the jaws open along the tool's y axis
    x = np.cross(y, z)
    if np.dot(x, reference_x) < 0.0:
        x, y = -x, -y
    return np.column_stack([x, y, z])


def pose(rotation: np.ndarray, position: ArrayLike) -> np.ndarray:
    """4x4 transform from a rotation matrix `(3, 3)` and a position `(3,)` in metres."""
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = position
    return t


class WaypointExpert:
    """Follows waypoints from the arm's current setpoint (or from the joint positions `start`);
    `action()` gives the next 7-D joint target (6 joints, jaw). Holds its last reachable command
    when IK fails. With `then`, once the waypoints are done it plans the rest from what it
    perceives at that moment (`then()`, called once; e.g. an object's pose in the jaws). With
    `touching` (True while the instrument touches what it should not), a guarded waypoint stops
    descending at the first touch: from then on the tool tip stays `BACK_OFF` above that height,
    as a surgeon lifts off what the instrument met instead of pressing on."""

    def __init__(
        self,
        psm: PSM,
        waypoints: list[Waypoint],
        start: np.ndarray | None = None,
        then: Callable[[], list[Waypoint]] | None = None,
        touching: Callable[[], bool] | None = None,
    ) -> None:
        self.psm = psm
        self.waypoints = waypoints
        self._then = then
        self._touching = touching
        self._floor = -np.inf
        self.index = 0
        self._dwell = 0
        self._q = (psm.setpoint_js().position if start is None else np.asarray(start)).copy()
        self._pose = psm.world_from_rcm @ psm.kinematics.fk(self._q)
        self._jaw = float(psm.jaw.setpoint_js().position[0])

    def restart(self, q: np.ndarray) -> None:
        """Go on from the joint positions `q` `(6,)` (e.g. measured) instead of the setpoint."""
        self._q = np.asarray(q, dtype=float).copy()
        self._pose = self.psm.world_from_rcm @ self.psm.kinematics.fk(self._q)

    @property
    def phase(self) -> str:
        return self.waypoints[min(self.index, len(self.waypoints) - 1)].name

    @property
    def finished(self) -> bool:
        return self.index >= len(self.waypoints) and self._then is None

    def action(self) -> np.ndarray:
        if self.index >= len(self.waypoints) and self._then is not None:
            self.waypoints = [*self.waypoints, *self._then()]
            self._then = None
        if not self.finished:
            wp = self.waypoints[self.index]
            if wp.guarded and self._touching is not None and self._floor == -np.inf:
                if self._touching():
                    self._floor = float(self._pose[2, 3]) + BACK_OFF
            reached = self._advance(wp)
            if reached:
                if self._dwell >= wp.dwell:
                    self.index += 1
                    self._dwell = 0
                else:
                    self._dwell += 1
        return np.append(self._q, self._jaw)

    def _advance(self, wp: Waypoint) -> bool:
        """Move the commanded pose one control period towards `wp`; True once there."""
        goal = wp.pose[:3, 3].copy()
        goal[2] = max(goal[2], self._floor)
        delta = goal - self._pose[:3, 3]
        distance = float(np.linalg.norm(delta))
        step = wp.speed * CONTROL_PERIOD
        rotations = Rotation.from_matrix(np.stack([self._pose[:3, :3], wp.pose[:3, :3]]))
        angle = float((rotations[0].inv() * rotations[1]).magnitude())
        fraction = 1.0
        if distance > step or angle > ANGULAR_SPEED * CONTROL_PERIOD:
            fraction = min(
                step / max(distance, 1e-12), ANGULAR_SPEED * CONTROL_PERIOD / max(angle, 1e-12)
            )
            fraction = min(fraction, 1.0)
        target = np.eye(4)
        target[:3, 3] = self._pose[:3, 3] + fraction * delta
        target[:3, :3] = Slerp([0.0, 1.0], rotations)(fraction).as_matrix()
        jaw_step = 8.0 * CONTROL_PERIOD
        self._jaw += float(np.clip(wp.jaw - self._jaw, -jaw_step, jaw_step))
        try:
            local = np.linalg.solve(self.psm.world_from_rcm, target)
            self._q = self.psm.kinematics.ik(local, self._q, max_iters=IK_ITERATIONS)
            self._pose = target
        except IKError:
            return False
        return fraction >= 1.0 and abs(wp.jaw - self._jaw) < 1e-9
