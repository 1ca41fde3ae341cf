"""Task objects built from primitives: curved needle, ring, post, tissue pad, board, blood pool,
tissue flap and its target mark, vessel phantom and shunt.

Sizes are those of dVRK training tasks: a half-circle needle of 8 mm radius (1.2 mm wire), a ring
of 7 mm radius (3 mm tube), a post of 2.5 mm radius, a tissue flap of 32 x 24 x 2 mm, a vessel of
2.2 mm inner radius and a shunt of 1.5 mm radius. Every function takes the PyBullet client
explicitly and returns the body id.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from twin.bullet import pb

NEEDLE_RADIUS = 0.008
NEEDLE_WIRE = 0.0006
NEEDLE_MASS = 0.002
NEEDLE_SEGMENTS = 9

RING_RADIUS = 0.007
RING_TUBE = 0.0015
RING_MASS = 0.003
RING_SEGMENTS = 14

POST_RADIUS = 0.0025
POST_HEIGHT = 0.025

PAD_HALF_EXTENTS = (0.035, 0.035, 0.003)
BOARD_HALF_EXTENTS = (0.045, 0.045, 0.003)

NEEDLE_RGBA = (0.85, 0.86, 0.9, 1.0)
RING_RGBA = (0.95, 0.55, 0.1, 1.0)
POST_RGBA = (0.15, 0.25, 0.75, 1.0)
PAD_RGBA = (0.93, 0.62, 0.62, 1.0)
BOARD_RGBA = (0.86, 0.80, 0.66, 1.0)
BLOOD_RGBA = (0.55, 0.02, 0.03, 1.0)
FLAP_RGBA = (0.72, 0.32, 0.34, 1.0)
MARK_RGBA = (0.1, 0.7, 0.3, 1.0)
VESSEL_RGBA = (0.78, 0.35, 0.38, 1.0)
CRADLE_RGBA = (0.7, 0.72, 0.76, 1.0)
SHUNT_RGBA = (0.92, 0.92, 0.95, 1.0)


@dataclass(frozen=True)
class Arc:
    """Segments of a circular arc of radius `radius` in the body's xy plane, centred on the body
    origin, from angle `start` to `end` (rad)."""

    radius: float
    start: float
    end: float
    segments: int

    def segment_angles(self) -> np.ndarray:
        edges = np.linspace(self.start, self.end, self.segments + 1)
        return (edges[:-1] + edges[1:]) / 2.0

    def segment_length(self) -> float:
        return abs(self.end - self.start) * self.radius / self.segments


def _arc_body(client: int, arc: Arc, tube: float, mass: float, rgba: tuple, pose: tuple) -> int:
    angles = arc.segment_angles()
    length = arc.segment_length()
    positions = [[arc.radius * np.cos(a), arc.radius * np.sin(a), 0.0] for a in angles]
    # A capsule's axis is its local z: turn it onto the arc's tangent (horizontal).
    orientations = [
        pb.getQuaternionFromEuler([np.pi / 2, 0.0, a], physicsClientId=client) for a in angles
    ]
    n = arc.segments
    collision = pb.createCollisionShapeArray(
        shapeTypes=[pb.GEOM_CAPSULE] * n,
        radii=[tube] * n,
        lengths=[length] * n,
        collisionFramePositions=positions,
        collisionFrameOrientations=orientations,
        physicsClientId=client,
    )
    visual = pb.createVisualShapeArray(
        shapeTypes=[pb.GEOM_CAPSULE] * n,
        radii=[tube] * n,
        lengths=[length] * n,
        rgbaColors=[list(rgba)] * n,
        visualFramePositions=positions,
        visualFrameOrientations=orientations,
        physicsClientId=client,
    )
    body = pb.createMultiBody(mass, collision, visual, pose[0], pose[1], physicsClientId=client)
    pb.changeDynamics(
        body,
        -1,
        lateralFriction=1.0,
        spinningFriction=0.001,
        rollingFriction=0.0001,
        physicsClientId=client,
    )
    return body


NEEDLE_ARC = Arc(NEEDLE_RADIUS, 0.0, np.pi, NEEDLE_SEGMENTS)
RING_ARC = Arc(RING_RADIUS, 0.0, 2 * np.pi, RING_SEGMENTS)


def make_needle(client: int, position: np.ndarray, yaw: float) -> int:
    """A half-circle suture needle lying flat; body origin at the arc's centre, wire centre
    height `position[2]`. The arc runs from angle 0 to pi in the body's xy plane."""
    quat = pb.getQuaternionFromEuler([0.0, 0.0, yaw], physicsClientId=client)
    return _arc_body(
        client, NEEDLE_ARC, NEEDLE_WIRE, NEEDLE_MASS, NEEDLE_RGBA, (list(position), quat)
    )


def make_ring(client: int, position: np.ndarray, yaw: float) -> int:
    """A ring lying flat; body origin at its centre."""
    quat = pb.getQuaternionFromEuler([0.0, 0.0, yaw], physicsClientId=client)
    return _arc_body(client, RING_ARC, RING_TUBE, RING_MASS, RING_RGBA, (list(position), quat))


def box_shapes(
    client: int, half_extents: Sequence[float], offset: Sequence[float], rgba: tuple
) -> tuple[int, int]:
    """The collision and visual shapes of a box of `half_extents`, centred at `offset` in the
    frame of the body or link that will carry them."""
    collision = pb.createCollisionShape(
        pb.GEOM_BOX,
        halfExtents=list(half_extents),
        collisionFramePosition=list(offset),
        physicsClientId=client,
    )
    visual = pb.createVisualShape(
        pb.GEOM_BOX,
        halfExtents=list(half_extents),
        visualFramePosition=list(offset),
        rgbaColor=list(rgba),
        physicsClientId=client,
    )
    return collision, visual


def make_box(
    client: int,
    half_extents: tuple[float, float, float],
    position: np.ndarray,
    rgba: tuple,
    yaw: float = 0.0,
) -> int:
    """A static box (mass 0) centred at `position`, turned by `yaw` about the vertical."""
    collision, visual = box_shapes(client, half_extents, [0.0, 0.0, 0.0], rgba)
    body = pb.createMultiBody(
        0.0, collision, visual, list(position), yaw_quaternion(client, yaw), physicsClientId=client
    )
    pb.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=client)
    return body


def make_post(client: int, base: np.ndarray) -> int:
    """A static vertical post standing on `base` (its bottom centre)."""
    collision = pb.createCollisionShape(
        pb.GEOM_CYLINDER, radius=POST_RADIUS, height=POST_HEIGHT, physicsClientId=client
    )
    visual = pb.createVisualShape(
        pb.GEOM_CYLINDER,
        radius=POST_RADIUS,
        length=POST_HEIGHT,
        rgbaColor=list(POST_RGBA),
        physicsClientId=client,
    )
    centre = np.asarray(base, dtype=float) + [0.0, 0.0, POST_HEIGHT / 2]
    return pb.createMultiBody(0.0, collision, visual, centre.tolist(), physicsClientId=client)


def make_blood_pool(client: int, centre: np.ndarray, radius: float) -> int:
    """A flat red disc (visual only, no collision) of `radius` lying at `centre`."""
    visual = pb.createVisualShape(
        pb.GEOM_CYLINDER,
        radius=radius,
        length=0.0006,
        rgbaColor=list(BLOOD_RGBA),
        physicsClientId=client,
    )
    return pb.createMultiBody(0.0, -1, visual, list(centre), physicsClientId=client)


def yaw_quaternion(client: int, yaw: float) -> list[float]:
    return list(pb.getQuaternionFromEuler([0.0, 0.0, yaw], physicsClientId=client))


FLAP_SEGMENTS = 4
FLAP_SEGMENT = 0.008
"""Length (m) of each rigid segment of the flap, from hinge to hinge."""
FLAP_WIDTH = 0.024
FLAP_THICKNESS = 0.002
"""m: at 1 mm TinyRenderer drew the mark under the flap through it (its depth resolution)."""
FLAP_SEGMENT_MASS = 0.0015
FLAP_LINK_INERTIA = 1e-6
"""kg m^2 of each of the flap's links about every axis: raised from the ~1e-8 of a thin 1.5 g
segment, at which its contacts with the pad are unstable (a flap let fall onto the pad from
0.6 rad ended with a segment folded back 180 degrees)."""
TAB_HALF_EXTENTS = (0.0006, 0.005, 0.0008)
"""The graspable ridge along the flap's free edge (thin across, along the edge, raised)."""
TAB_CENTRE = (-TAB_HALF_EXTENTS[0] - 0.0004, 0.0, FLAP_THICKNESS / 2 + TAB_HALF_EXTENTS[2])
"""The ridge's centre in the tab's frame: just inside the free edge, on top of the flap."""


def make_flap(client: int, hinge: np.ndarray, yaw: float) -> int:
    """A tissue flap lying flat: a static strip along the fixed edge (the base, centred on the
    hinge line at `hinge`, running along the body's y axis), `FLAP_SEGMENTS` segments joined by
    revolute hinges about y and extending along +x, and the tab, a ridge fixed on top of the
    free edge (the last link). A segment's frame is at its hinge, its centre of mass at its middle;
    the tab's frame is its centre of mass, on the free edge at the flap's mid-plane."""
    offset = [FLAP_SEGMENT / 2, 0.0, 0.0]
    segment = [FLAP_SEGMENT / 2, FLAP_WIDTH / 2, FLAP_THICKNESS / 2]
    segment_shape, segment_visual = box_shapes(client, segment, offset, FLAP_RGBA)
    tab_shape, tab_visual = box_shapes(client, TAB_HALF_EXTENTS, TAB_CENTRE, FLAP_RGBA)
    strip = [0.001, FLAP_WIDTH / 2, FLAP_THICKNESS / 2]
    base_shape, base_visual = box_shapes(client, strip, [-0.001, 0.0, 0.0], FLAP_RGBA)
    n = FLAP_SEGMENTS + 1
    body = pb.createMultiBody(
        0.0,
        base_shape,
        base_visual,
        list(hinge),
        yaw_quaternion(client, yaw),
        linkMasses=[FLAP_SEGMENT_MASS] * FLAP_SEGMENTS + [FLAP_SEGMENT_MASS / 4],
        linkCollisionShapeIndices=[segment_shape] * FLAP_SEGMENTS + [tab_shape],
        linkVisualShapeIndices=[segment_visual] * FLAP_SEGMENTS + [tab_visual],
        linkPositions=[[0.0, 0.0, 0.0]] + [[FLAP_SEGMENT, 0.0, 0.0]] * FLAP_SEGMENTS,
        linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
        linkInertialFramePositions=[offset] * FLAP_SEGMENTS + [[0.0, 0.0, 0.0]],
        linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
        linkParentIndices=list(range(n)),
        linkJointTypes=[pb.JOINT_REVOLUTE] * FLAP_SEGMENTS + [pb.JOINT_FIXED],
        linkJointAxis=[[0.0, 1.0, 0.0]] * n,
        physicsClientId=client,
    )
    pb.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=client)
    for link in range(n):
        pb.changeDynamics(
            body,
            link,
            lateralFriction=0.8,
            localInertiaDiagonal=[FLAP_LINK_INERTIA] * 3,
            physicsClientId=client,
        )
    return body


def make_mark(client: int, centre: np.ndarray, radius: float) -> int:
    """A flat coloured disc (visual only, no collision) of `radius` lying at `centre`."""
    visual = pb.createVisualShape(
        pb.GEOM_CYLINDER,
        radius=radius,
        length=0.0002,
        rgbaColor=list(MARK_RGBA),
        physicsClientId=client,
    )
    return pb.createMultiBody(0.0, -1, visual, list(centre), physicsClientId=client)


VESSEL_INNER_RADIUS = 0.0022
VESSEL_WALL = 0.002
VESSEL_LENGTH = 0.022
VESSEL_SEGMENTS = 12
SHUNT_RADIUS = 0.0015
SHUNT_LENGTH = 0.016
SHUNT_MASS = 0.002


def make_vessel(client: int, opening: np.ndarray, yaw: float) -> int:
    """A static hollow vessel lying along the body's +x axis from its opening at `opening` (the
    centre of the open end, on the axis): `VESSEL_SEGMENTS` wall boxes around the axis, whose
    inner faces are `VESSEL_INNER_RADIUS` from it, so a shunt off the axis meets the rim."""
    angles = 2 * np.pi * (np.arange(VESSEL_SEGMENTS) + 0.5) / VESSEL_SEGMENTS
    middle = VESSEL_INNER_RADIUS + VESSEL_WALL / 2
    half = [
        VESSEL_LENGTH / 2,
        VESSEL_WALL / 2,
        (VESSEL_INNER_RADIUS + VESSEL_WALL) * np.tan(np.pi / VESSEL_SEGMENTS),
    ]
    positions = [[VESSEL_LENGTH / 2, middle * np.cos(a), middle * np.sin(a)] for a in angles]
    orientations = [
        pb.getQuaternionFromEuler([a, 0.0, 0.0], physicsClientId=client) for a in angles
    ]
    n = VESSEL_SEGMENTS
    collision = pb.createCollisionShapeArray(
        shapeTypes=[pb.GEOM_BOX] * n,
        halfExtents=[half] * n,
        collisionFramePositions=positions,
        collisionFrameOrientations=orientations,
        physicsClientId=client,
    )
    visual = pb.createVisualShapeArray(
        shapeTypes=[pb.GEOM_BOX] * n,
        halfExtents=[half] * n,
        rgbaColors=[list(VESSEL_RGBA)] * n,
        visualFramePositions=positions,
        visualFrameOrientations=orientations,
        physicsClientId=client,
    )
    return pb.createMultiBody(
        0.0, collision, visual, list(opening), yaw_quaternion(client, yaw), physicsClientId=client
    )


def make_shunt(client: int, centre: np.ndarray, yaw: float) -> int:
    """A shunt: a rigid cylinder lying with its axis along the body's x axis (front end at +x),
    body origin at its centre."""
    along_x = pb.getQuaternionFromEuler([0.0, np.pi / 2, 0.0], physicsClientId=client)
    collision = pb.createCollisionShape(
        pb.GEOM_CYLINDER,
        radius=SHUNT_RADIUS,
        height=SHUNT_LENGTH,
        collisionFrameOrientation=along_x,
        physicsClientId=client,
    )
    visual = pb.createVisualShape(
        pb.GEOM_CYLINDER,
        radius=SHUNT_RADIUS,
        length=SHUNT_LENGTH,
        visualFrameOrientation=along_x,
        rgbaColor=list(SHUNT_RGBA),
        physicsClientId=client,
    )
    body = pb.createMultiBody(
        SHUNT_MASS,
        collision,
        visual,
        list(centre),
        yaw_quaternion(client, yaw),
        physicsClientId=client,
    )
    pb.changeDynamics(
        body,
        -1,
        lateralFriction=1.0,
        rollingFriction=0.002,
        spinningFriction=0.002,
        physicsClientId=client,
    )
    return body
