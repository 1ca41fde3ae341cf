"""Tissue retraction."""

from __future__ import annotations

import numpy as np

from scenarios.base import TASKS, Task
from scenarios.expert import Waypoint, WaypointExpert, pose, top_down_grasp_rotation
from scenarios.objects import (
    FLAP_SEGMENT,
    FLAP_SEGMENTS,
    FLAP_THICKNESS,
    PAD_HALF_EXTENTS,
    PAD_RGBA,
    TAB_CENTRE,
    TAB_HALF_EXTENTS,
    make_box,
    make_flap,
    make_mark,
)
from twin.arm import link_pose
from twin.bullet import pb
from twin.camera import FIXED_EYE

PAD_CENTRE = np.array([0.0, 0.0])
PAD_TOP = 2 * PAD_HALF_EXTENTS[2]
FLAP_LENGTH = FLAP_SEGMENTS * FLAP_SEGMENT
FLAP_YAW = float(np.arctan2(FIXED_EYE[1], FIXED_EYE[0]))
"""The flap's free edge faces the fixed camera, so that a flap drawn back uncovers the target
towards it (and the tool, behind the target, does not hide it)."""
HINGE_STIFFNESS = 6e-4
"""N m/rad of each hinge's spring towards the flat flap."""
HINGE_DAMPING = 2.5e-5
"""N m s/rad of each hinge's damper: about half of critical for the links' inertia
(`FLAP_LINK_INERTIA`), and applied explicitly at 240 Hz well under the 2 I / dt at which it would
go unstable."""
LOCK_TORQUE = 1.0
"""N m a locked hinge holds with: far more than a grasp's grip can pull on it."""
MARK_RADIUS = 0.003
GRASP_DEPTH = 0.0045
"""How far below the jaw pivot the tab's top sits in a nominal grasp."""
RETRACTION = ((0.85, 0.35), (0.5, 0.65), (0.08, 0.6))
"""The expert's path for the tab after the grasp, as (distance along the flap from the hinge
line, height above the pad) in flap lengths: lift, fold, draw back."""
VISIBLE_SHARE = 0.75
"""Share of the target's test points the fixed camera must see for success."""
LIFTED = 0.01


@TASKS.register("tissue_retraction")
class TissueRetraction(Task):
    """Retract a tissue flap to uncover a target underneath.

    Task description: a tissue flap (32 x 24 x 2 mm, four rigid segments on sprung hinges)
    lies on a pad, fixed along one edge; a green mark on the pad lies under it. The PSM grasps
    the ridge along the flap's free edge, lifts it, folds the flap back over its fixed edge and
    holds it there, uncovering the mark.
    Randomisations: the flap's hinge line (±4 mm in x and y) and heading (±15°); the mark's place
    under the flap (40-60% of its length from the fixed edge, ±5 mm across); the expert's grasp
    point (±0.4 mm), grasp depth (±0.5 mm) and speeds (±15%).
    Success conditions: at the end the tab is held and at least 75% of nine points on the mark are
    in sight of the fixed camera (ray tests from its eye).

    The pad and the flap are soft: the jaw fingers may sink into them (their collisions with the
    pad and with every part of the flap are off; a grasp holds the tab).
    """

    name = "tissue_retraction"
    instruction = "Grasp the edge of the tissue flap and fold it back to uncover the target."
    max_steps = 60
    surface_height = PAD_TOP

    def build(self, rng: np.random.Generator) -> None:
        c = self.world.client
        self.pad = make_box(
            c, PAD_HALF_EXTENTS, np.array([*PAD_CENTRE, PAD_HALF_EXTENTS[2]]), PAD_RGBA
        )
        self.yaw = FLAP_YAW + float(rng.uniform(-0.26, 0.26))
        forward = self._forward()
        centre = PAD_CENTRE - 0.5 * FLAP_LENGTH * forward + rng.uniform(-0.004, 0.004, size=2)
        self.hinge = np.array([*centre, PAD_TOP + FLAP_THICKNESS / 2])
        along, across = rng.uniform(0.4, 0.6) * FLAP_LENGTH, rng.uniform(-0.005, 0.005)
        side = np.array([-forward[1], forward[0]])
        self.mark_centre = np.array([*(centre + along * forward + across * side), PAD_TOP + 2e-4])
        self.mark = make_mark(c, self.mark_centre, MARK_RADIUS)
        self.flap = make_flap(c, self.hinge, self.yaw)
        self.attach_object(self.flap, self.pad, link=FLAP_SEGMENTS, fingers_pass=True)  # the tab
        self.hinges = list(range(FLAP_SEGMENTS))
        self.locked = False
        pb.setJointMotorControlArray(
            self.flap,
            self.hinges,
            pb.VELOCITY_CONTROL,
            forces=[0.0] * FLAP_SEGMENTS,
            physicsClientId=c,
        )
        self.world.substep_hooks.append(self._springs)

    def _forward(self) -> np.ndarray:
        return np.array([np.cos(self.yaw), np.sin(self.yaw)])

    def _springs(self, _step: int) -> None:
        """Each hinge's spring-damper torque towards the flat flap (none while locked)."""
        if self.locked:
            return
        c = self.world.client
        states = pb.getJointStates(self.flap, self.hinges, physicsClientId=c)
        torques = [-HINGE_STIFFNESS * q - HINGE_DAMPING * qd for q, qd, *_ in states]
        pb.setJointMotorControlArray(
            self.flap, self.hinges, pb.TORQUE_CONTROL, forces=torques, physicsClientId=c
        )

    def lock(self) -> None:
        """Hold every hinge where it is (a position motor each, `LOCK_TORQUE`): the flap no longer
        moves. Not by fixed constraints to the world: on top of the hinges they over-constrain
        the flap, and the solver's error made the wrist and the fingers chatter nearby."""
        self.locked = True
        c = self.world.client
        states = pb.getJointStates(self.flap, self.hinges, physicsClientId=c)
        pb.setJointMotorControlArray(
            self.flap,
            self.hinges,
            pb.POSITION_CONTROL,
            targetPositions=[q for q, *_ in states],
            forces=[LOCK_TORQUE] * FLAP_SEGMENTS,
            physicsClientId=c,
        )

    def shift(self, offset: np.ndarray) -> None:
        """Move the pad, the flap and the mark together by `offset` `(2,)` m."""
        c = self.world.client
        for body in (self.pad, self.flap, self.mark):
            position, orientation = pb.getBasePositionAndOrientation(body, physicsClientId=c)
            moved = [position[0] + offset[0], position[1] + offset[1], position[2]]
            pb.resetBasePositionAndOrientation(body, moved, orientation, physicsClientId=c)
        self.hinge[:2] += offset
        self.mark_centre[:2] += offset

    def grasp_point(self) -> tuple[np.ndarray, np.ndarray]:
        """World position of the middle of the tab's top and the free edge's direction there."""
        tab = link_pose(self.world.client, self.flap, self.object_link)
        top = np.asarray(TAB_CENTRE) + [0.0, 0.0, TAB_HALF_EXTENTS[2]]
        return tab[:3, :3] @ top + tab[:3, 3], tab[:3, 1].copy()

    def expert(self, rng: np.random.Generator) -> WaypointExpert:
        psm = self.world.psm
        top, edge = self.grasp_point()
        top = top + np.append(rng.normal(0.0, 0.0004, size=2), 0.0)
        rotation = top_down_grasp_rotation(edge, psm.measured_cp()[:3, 0])
        depth = GRASP_DEPTH + float(rng.uniform(-0.0005, 0.0005))
        speed = float(rng.uniform(0.85, 1.15))
        grasp_z = top[2] + depth - 2 * TAB_HALF_EXTENTS[2]
        return WaypointExpert(
            psm,
            [
                Waypoint("approach", pose(rotation, top + [0, 0, 0.02 + depth]), 1.0, 0.04 * speed),
                Waypoint("descend", pose(rotation, [*top[:2], grasp_z]), 1.0, 0.02 * speed),
                Waypoint("close", pose(rotation, [*top[:2], grasp_z]), -0.2, 0.02, dwell=3),
                *self._retraction(rotation, depth, speed),
            ],
        )

    def expert_from_here(self, rng: np.random.Generator) -> WaypointExpert:
        """With the tab held: the rest of the retraction from where the tool is, for the grasp
        the jaws really have (the tool tip's height above the tab, measured); otherwise the
        whole task from where the flap lies."""
        if not self.grasp.held:
            return self.expert(rng)
        psm = self.world.psm
        tip = psm.measured_cp()
        depth = float(tip[2, 3] - self.object_position()[2])
        speed = float(rng.uniform(0.85, 1.15))
        along = self._along(tip[:2, 3])
        path = self._retraction(tip[:3, :3], depth, speed)
        ahead = [
            wp
            for wp, (x, _) in zip(path[:-1], RETRACTION, strict=True)
            if x * FLAP_LENGTH < along - 0.002
        ]
        return WaypointExpert(psm, [*ahead, path[-1]], start=psm.measured_js().position)

    def _along(self, xy: np.ndarray) -> float:
        """Distance (m) of `xy` from the hinge line along the flap."""
        return float(np.dot(xy - self.hinge[:2], self._forward()))

    def _retraction(self, rotation: np.ndarray, depth: float, speed: float) -> list[Waypoint]:
        """With the tab held `depth` below the tool tip: lift, fold and draw the flap back along
        `RETRACTION`, then hold."""
        forward = self._forward()
        names = ("lift", "fold", "draw_back")
        waypoints = []
        for name, (along, height) in zip(names, RETRACTION, strict=True):
            xy = self.hinge[:2] + along * FLAP_LENGTH * forward
            z = PAD_TOP + height * FLAP_LENGTH + depth
            waypoints.append(Waypoint(name, pose(rotation, [*xy, z]), -0.2, 0.025 * speed))
        last = waypoints[-1].pose
        return [*waypoints, Waypoint("hold", last, -0.2, 0.02, dwell=10**6)]

    def object_touches_scene(self) -> bool:
        """Always: the flap is fixed along its edge, so a tool holding the tab is pulled by it."""
        return True

    def mark_points(self) -> np.ndarray:
        """Nine test points `(9, 3)` on the target mark: its centre and eight around it."""
        angles = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
        ring = 0.7 * MARK_RADIUS * np.stack([np.cos(angles), np.sin(angles), 0 * angles], axis=1)
        return self.mark_centre + np.vstack([np.zeros(3), ring]) + [0.0, 0.0, 1e-4]

    def visible_share(self) -> float:
        """Share of `mark_points` in sight of the fixed camera (nothing on the ray from its eye)."""
        points = self.mark_points()
        hits = pb.rayTestBatch(
            [FIXED_EYE.tolist()] * len(points),
            points.tolist(),
            physicsClientId=self.world.client,
        )
        return float(np.mean([hit[0] < 0 for hit in hits]))

    def evaluate(self) -> dict[str, bool]:
        held = self.grasp.held
        lifted = bool(self.object_position()[2] - PAD_TOP >= LIFTED)
        uncovered = bool(self.visible_share() >= VISIBLE_SHARE)
        grasped = any(e.kind == "made" for e in self.grasp.events)
        success = bool(held and uncovered)
        return {
            "success": success,
            "failed": not success,
            "grasped": grasped,
            "held": held,
            "lifted": lifted,
            "uncovered": uncovered,
        }

    def in_transport(self) -> bool:
        return self.grasp.held and self.object_position()[2] - PAD_TOP > 0.004
