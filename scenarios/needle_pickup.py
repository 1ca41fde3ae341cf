"""Needle pickup."""

from __future__ import annotations

import numpy as np

from scenarios.base import TASKS, Task
from scenarios.expert import Waypoint, WaypointExpert, pose, top_down_grasp_rotation
from scenarios.objects import (
    NEEDLE_RADIUS,
    NEEDLE_WIRE,
    PAD_HALF_EXTENTS,
    PAD_RGBA,
    make_box,
    make_needle,
)
from twin.arm import link_pose

PAD_CENTRE = np.array([0.01, 0.005])
PAD_TOP = 2 * PAD_HALF_EXTENTS[2]
GRASP_DEPTH = 0.005
"""How far past the jaw pivot the needle's wire sits in a nominal grasp (mid-jaw)."""
LIFT_SUCCESS = 0.03


@TASKS.register("needle_pickup")
class NeedlePickup(Task):
    """Pick up a curved suture needle from a tissue pad.

    Task description: a half-circle suture needle (8 mm radius) lies flat on a tissue pad; the PSM
    reaches it, grasps it at the middle of its arc with the jaws and lifts it to a goal height.
    Randomisations: the needle's position on the pad (±15 mm in x and y) and its heading
    (uniform over a full turn); the goal height (40-55 mm above the pad); the expert's grasp point
    (±0.4 mm), grasp depth (±0.7 mm) and speeds (±15%).
    Success conditions: at the end of the episode the needle is held by the jaws and its lowest
    point is at least 30 mm above the pad.

    The pad is soft: the jaw fingers may sink into it (their collisions with the pad are off).
    """

    name = "needle_pickup"
    instruction = "Pick up the needle from the tissue pad and lift it."
    max_steps = 60
    surface_height = PAD_TOP

    def build(self, rng: np.random.Generator) -> None:
        c = self.world.client
        self.pad = make_box(
            c, PAD_HALF_EXTENTS, np.array([*PAD_CENTRE, PAD_HALF_EXTENTS[2]]), PAD_RGBA
        )
        centre = PAD_CENTRE + rng.uniform(-0.015, 0.015, size=2)
        self.place_needle(
            np.array([*centre, PAD_TOP + NEEDLE_WIRE]), float(rng.uniform(0, 2 * np.pi))
        )
        self.goal_height = float(rng.uniform(0.040, 0.055))

    def place_needle(self, position: np.ndarray, yaw: float) -> None:
        """Put the needle (arc centre at `position`, heading `yaw`) into the scene."""
        self.attach_object(make_needle(self.world.client, position, yaw), self.pad)

    def grasp_point(self, heading_error: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """World position of the middle of the needle's arc and the arc's tangent there. With a
        `heading_error` (radians): where the middle would be were the needle turned by that much
        about its arc's centre (still on the wire while the error is under 90 degrees)."""
        body = link_pose(self.world.client, self.object, -1)
        c, s = np.cos(heading_error), np.sin(heading_error)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ body[:3, :3]
        point = rotation @ np.array([0.0, NEEDLE_RADIUS, 0.0]) + body[:3, 3]
        tangent = rotation @ np.array([1.0, 0.0, 0.0])
        return point, tangent

    def expert(self, rng: np.random.Generator, heading_error: float = 0.0) -> WaypointExpert:
        """The scripted grasp at the arc's middle; `heading_error` (radians) makes it misjudge the
        needle's heading by that much (`benchmarks/needle_heading_error.py`)."""
        psm = self.world.psm
        point, tangent = self.grasp_point(heading_error)
        point = point + np.append(rng.normal(0.0, 0.0004, size=2), 0.0)
        rotation = top_down_grasp_rotation(tangent, psm.measured_cp()[:3, 0])
        depth = GRASP_DEPTH + float(rng.uniform(-0.0007, 0.0007))
        speed = float(rng.uniform(0.85, 1.15))
        grasp_z = point[2] + depth
        above = point + [0.0, 0.0, 0.02 + depth]
        return WaypointExpert(
            psm,
            [
                Waypoint("approach", pose(rotation, above), jaw=0.9, speed=0.04 * speed),
                Waypoint("descend", pose(rotation, [*point[:2], grasp_z]), 0.9, 0.02 * speed),
                Waypoint("close", pose(rotation, [*point[:2], grasp_z]), -0.2, 0.02, dwell=3),
                *self._lift(rotation, point[:2], depth, speed),
            ],
        )

    def expert_from_here(self, rng: np.random.Generator) -> WaypointExpert:
        """With the needle held: lift it to the goal height for the grasp the jaws really have
        (the tool tip's height above the wire, measured); otherwise the whole task from where the
        needle lies."""
        if not self.grasp.held:
            return self.expert(rng)
        psm = self.world.psm
        tip = psm.measured_cp()
        depth = float(tip[2, 3] - self.object_position()[2])
        speed = float(rng.uniform(0.85, 1.15))
        lift = self._lift(tip[:3, :3], tip[:2, 3], depth, speed)
        return WaypointExpert(psm, lift, start=psm.measured_js().position)

    def _lift(
        self, rotation: np.ndarray, xy: np.ndarray, depth: float, speed: float
    ) -> list[Waypoint]:
        """From a grasp at `xy` with the tool tip `depth` above the wire: lift to the goal
        height and hold."""
        lift_z = PAD_TOP + self.goal_height + NEEDLE_WIRE + depth
        return [
            Waypoint("lift", pose(rotation, [*xy, lift_z]), -0.2, 0.03 * speed),
            Waypoint("hold", pose(rotation, [*xy, lift_z]), -0.2, 0.03, dwell=10**6),
        ]

    def lowest_point(self) -> float:
        return float(self.object_position()[2] - NEEDLE_WIRE)

    def evaluate(self) -> dict[str, bool]:
        held = self.grasp.held
        lifted = bool(self.lowest_point() - PAD_TOP >= LIFT_SUCCESS)
        grasped = any(e.kind == "made" for e in self.grasp.events)
        success = bool(held and lifted)
        return {
            "success": success,
            "failed": not success,
            "grasped": grasped,
            "held": held,
            "lifted": lifted,
        }

    def in_transport(self) -> bool:
        return self.grasp.held and self.lowest_point() - PAD_TOP > 0.006
