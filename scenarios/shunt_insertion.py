"""Shunt insertion."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from scenarios.base import TASKS, Task
from scenarios.expert import Waypoint, WaypointExpert, pose, top_down_grasp_rotation
from scenarios.objects import (
    CRADLE_RGBA,
    PAD_HALF_EXTENTS,
    PAD_RGBA,
    SHUNT_LENGTH,
    SHUNT_RADIUS,
    VESSEL_INNER_RADIUS,
    VESSEL_LENGTH,
    VESSEL_WALL,
    make_box,
    make_shunt,
    make_vessel,
)
from twin.arm import link_pose

PAD_CENTRE = np.array([0.0, 0.005])
PAD_TOP = 2 * PAD_HALF_EXTENTS[2]
AXIS_HEIGHT = 0.008
"""Height of the vessel's axis above the pad (it lies on a cradle)."""
VESSEL_YAW = np.pi / 2
"""The vessel runs away from the fixed camera (along +y), its opening towards the shunt."""
GRASP_BACK = 0.0055
"""The expert grasps the shunt this far behind its centre (2.5 mm from its rear end)."""
GRASP_DEPTH = 0.0055
"""How far below the jaw pivot the shunt's axis sits in a nominal grasp."""
CARRY_CLEARANCE = 0.007
"""Height of the shunt's axis above the vessel's while carried."""
STANDOFF = 0.004
"""Gap between the shunt's front end and the opening when lined up, before the insertion."""
INSERT_DEPTH = 0.008
"""How far the expert pushes the front end past the opening: pushed further, the wrist's clevis,
3.5 mm behind the opening then, would touch the vessel's rim."""
SUCCESS_DEPTH = 0.005
RADIAL_TOLERANCE = VESSEL_INNER_RADIUS - SHUNT_RADIUS + 0.0005
ANGLE_TOLERANCE = np.radians(15.0)


@TASKS.register("shunt_insertion")
class ShuntInsertion(Task):
    """Insert a shunt into a vessel.

    Task description: a vessel phantom (a tube of 2.2 mm inner radius, 22 mm long) lies on a
    cradle with its opening towards a shunt (a rigid cylinder, 1.5 mm radius, 16 mm long) lying on
    the pad in front of it. The PSM grasps the shunt near its rear end, lifts it, turns it onto
    the vessel's axis, lines it up in front of the opening, pushes it in, releases it and
    withdraws. The wall is a ring of rigid segments: a shunt more than 0.7 mm off the axis meets
    the rim and does not enter.
    Randomisations: the vessel's opening (±4 mm in x and y) and heading (±20°); the shunt's place
    (20 mm in front of the opening, ±4 mm across and ±3 mm along) and heading (±30° from the
    vessel's); the expert's grasp point (±0.4 mm across, ±0.5 mm along the shunt), grasp depth
    (±0.5 mm) and speeds (±15%).
    Success conditions: at the end the shunt is released, its front end at least 5 mm inside the
    opening and within 1.2 mm of the vessel's axis, and its axis within 15° of the vessel's.

    The pad is soft: the jaw fingers may sink into it (their collisions with it are off); they do
    not collide with the shunt either (a grasp holds it; opening jaws leave it where it is).
    """

    name = "shunt_insertion"
    instruction = "Grasp the shunt, align it with the vessel and insert it."
    max_steps = 80
    surface_height = PAD_TOP

    def build(self, rng: np.random.Generator) -> None:
        c = self.world.client
        self.pad = make_box(
            c, PAD_HALF_EXTENTS, np.array([*PAD_CENTRE, PAD_HALF_EXTENTS[2]]), PAD_RGBA
        )
        self.vessel_yaw = VESSEL_YAW + float(rng.uniform(-0.35, 0.35))
        axis = self.axis()
        opening_xy = PAD_CENTRE + np.array([0.0, 0.002]) + rng.uniform(-0.004, 0.004, size=2)
        self.opening = np.array([*opening_xy, PAD_TOP + AXIS_HEIGHT])
        self.vessel = make_vessel(c, self.opening, self.vessel_yaw)
        outer = VESSEL_INNER_RADIUS + VESSEL_WALL
        cradle_height = AXIS_HEIGHT - outer
        self.cradle = make_box(
            c,
            (VESSEL_LENGTH / 2, outer, cradle_height / 2),
            np.array([*(opening_xy + VESSEL_LENGTH / 2 * axis[:2]), PAD_TOP + cradle_height / 2]),
            CRADLE_RGBA,
            yaw=self.vessel_yaw,
        )
        side = np.array([-axis[1], axis[0]])
        front = 0.020 + float(rng.uniform(-0.003, 0.003))
        centre = opening_xy - front * axis[:2] + float(rng.uniform(-0.004, 0.004)) * side
        yaw = self.vessel_yaw + float(rng.uniform(-0.52, 0.52))
        shunt = make_shunt(c, np.array([*centre, PAD_TOP + SHUNT_RADIUS]), yaw)
        self.attach_object(shunt, self.pad, fingers_pass=True)

    def axis(self) -> np.ndarray:
        """The vessel's axis `(3,)`, horizontal, from its opening inwards."""
        return np.array([np.cos(self.vessel_yaw), np.sin(self.vessel_yaw), 0.0])

    def shunt_pose(self) -> np.ndarray:
        """The shunt's pose (4x4, world): x along its axis towards its front end."""
        return link_pose(self.world.client, self.object, -1)

    def front_end(self) -> np.ndarray:
        shunt = self.shunt_pose()
        return shunt[:3, 3] + SHUNT_LENGTH / 2 * shunt[:3, 0]

    def depth_inside(self) -> float:
        """How far (m) the shunt's front end is past the opening, along the vessel's axis."""
        return float(np.dot(self.front_end() - self.opening, self.axis()))

    def grasp_point(self) -> tuple[np.ndarray, np.ndarray]:
        """The point on the shunt's axis `GRASP_BACK` behind its centre, and the axis there."""
        shunt = self.shunt_pose()
        return shunt[:3, 3] - GRASP_BACK * shunt[:3, 0], shunt[:3, 0].copy()

    def expert(self, rng: np.random.Generator) -> WaypointExpert:
        psm = self.world.psm
        point, along = self.grasp_point()
        across = np.array([-along[1], along[0], 0.0])
        point = point + float(rng.uniform(-0.0005, 0.0005)) * along
        point = point + float(rng.normal(0.0, 0.0004)) * across
        rotation = top_down_grasp_rotation(along, psm.measured_cp()[:3, 0])
        depth = GRASP_DEPTH + float(rng.uniform(-0.0005, 0.0005))
        speed = float(rng.uniform(0.85, 1.15))
        grasp = pose(rotation, [*point[:2], point[2] + depth])
        return WaypointExpert(
            psm,
            [
                Waypoint(
                    "approach", pose(rotation, point + [0, 0, 0.02 + depth]), 1.0, 0.04 * speed
                ),
                Waypoint("descend", grasp, 1.0, 0.02 * speed),
                Waypoint("close", grasp, -0.2, 0.02, dwell=3),
            ],
            then=lambda: self._insertion(speed),
        )

    def expert_from_here(self, rng: np.random.Generator) -> WaypointExpert:
        """With the shunt held: the insertion for the grasp the jaws really have; otherwise the
        whole task from where it lies."""
        if not self.grasp.held:
            return self.expert(rng)
        psm = self.world.psm
        speed = float(rng.uniform(0.85, 1.15))
        return WaypointExpert(psm, self._insertion(speed), start=psm.measured_js().position)

    def _insertion(self, speed: float) -> list[Waypoint]:
        """For the shunt where it is in the jaws now (its pose in the tool tip's frame, as a
        surgeon sees it once it is grasped): lift it, turn it onto the vessel's axis in front of
        the opening, lower it onto the axis, push it in, release, withdraw."""
        axis = self.axis()
        shunt = self.shunt_pose()
        tip_from_shunt = np.linalg.solve(self.world.psm.measured_cp(), shunt)
        turn, _ = Rotation.align_vectors([axis], [shunt[:3, 0]])
        aligned = turn.as_matrix() @ shunt[:3, :3]
        carry_z = self.opening[2] + CARRY_CLEARANCE
        lined_up = self.opening - (SHUNT_LENGTH / 2 + STANDOFF) * axis
        inserted = self.opening + (INSERT_DEPTH - SHUNT_LENGTH / 2) * axis
        tip_from = np.linalg.inv(tip_from_shunt)

        def tip(rotation: np.ndarray, centre: ArrayLike) -> np.ndarray:
            return pose(rotation, centre) @ tip_from

        lifted = tip(shunt[:3, :3], [*shunt[:2, 3], carry_z])
        over = tip(aligned, [*lined_up[:2], carry_z])
        line_up, insert = tip(aligned, lined_up), tip(aligned, inserted)
        withdrawn = pose(insert[:3, :3], insert[:3, 3] + [0.0, 0.0, 0.015])
        return [
            Waypoint("lift", lifted, -0.2, 0.03 * speed),
            Waypoint("align", over, -0.2, 0.03 * speed),
            Waypoint("line_up", line_up, -0.2, 0.015 * speed, dwell=2),
            Waypoint("insert", insert, -0.2, 0.01 * speed, dwell=2),
            Waypoint("release", insert, 1.0, 0.02, dwell=3),
            Waypoint("withdraw", withdrawn, 1.0, 0.03 * speed),
            Waypoint("rest", withdrawn, 1.0, 0.03, dwell=10**6),
        ]

    def near_opening(self) -> bool:
        """The shunt is held on its way in, its front end within 8 mm of the opening."""
        return self.grasp.held and -0.008 < self.depth_inside() < 0.0

    def goal_offset(self) -> np.ndarray:
        """The shunt's centre relative to where the insertion puts it."""
        goal = self.opening + (INSERT_DEPTH - SHUNT_LENGTH / 2) * self.axis()
        return self.shunt_pose()[:3, 3] - goal

    def evaluate(self) -> dict[str, bool]:
        released = not self.grasp.held
        axis, front = self.axis(), self.front_end()
        depth = self.depth_inside()
        radial = float(np.linalg.norm(front - self.opening - depth * axis))
        angle = float(np.arccos(np.clip(abs(np.dot(self.shunt_pose()[:3, 0], axis)), 0, 1)))
        inserted = bool(depth >= SUCCESS_DEPTH and radial <= RADIAL_TOLERANCE)
        aligned = bool(angle <= ANGLE_TOLERANCE)
        grasped = any(e.kind == "made" for e in self.grasp.events)
        success = bool(released and inserted and aligned)
        return {
            "success": success,
            "failed": not success,
            "grasped": grasped,
            "released": released,
            "inserted": inserted,
            "aligned": aligned,
        }

    def in_transport(self) -> bool:
        lifted = self.shunt_pose()[2, 3] - PAD_TOP > SHUNT_RADIUS + 0.003
        return self.grasp.held and lifted and self.depth_inside() < 0.0
