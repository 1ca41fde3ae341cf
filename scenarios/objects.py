"""Task objects built from primitives: curved needle, ring, post, tissue pad, board, blood pool.

Sizes are those of dVRK training tasks: a half-circle needle of 8 mm radius (1.2 mm wire), a ring
of 7 mm radius (3 mm tube) and a post of 2.5 mm radius. Every function takes the PyBullet client
explicitly and returns the body id.
"""

from __future__ import annotations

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

PAD_HALF_EXTENTS = (0.035, 0.035, 0.002)
BOARD_HALF_EXTENTS = (0.045, 0.045, 0.0015)

NEEDLE_RGBA = (0.85, 0.86, 0.9, 1.0)
RING_RGBA = (0.95, 0.55, 0.1, 1.0)
POST_RGBA = (0.15, 0.25, 0.75, 1.0)
PAD_RGBA = (0.93, 0.62, 0.62, 1.0)
BOARD_RGBA = (0.86, 0.80, 0.66, 1.0)
BLOOD_RGBA = (0.55, 0.02, 0.03, 1.0)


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


def make_box(
    client: int, half_extents: tuple[float, float, float], position: np.ndarray, rgba: tuple
) -> int:
    """A static box (mass 0) centred at `position`."""
    collision = pb.createCollisionShape(
        pb.GEOM_BOX, halfExtents=half_extents, physicsClientId=client
    )
    visual = pb.createVisualShape(
        pb.GEOM_BOX, halfExtents=half_extents, rgbaColor=list(rgba), physicsClientId=client
    )
    body = pb.createMultiBody(0.0, collision, visual, list(position), physicsClientId=client)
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
