"""Ring over post."""

from __future__ import annotations

import numpy as np

from scenarios.base import TASKS, Task
from scenarios.contact import unintended_contacts
from scenarios.expert import Waypoint, WaypointExpert, pose, top_down_grasp_rotation
from scenarios.objects import (
    BOARD_HALF_EXTENTS,
    BOARD_RGBA,
    POST_HEIGHT,
    POST_RADIUS,
    RING_RADIUS,
    RING_TUBE,
    make_box,
    make_post,
    make_ring,
)
from twin.bullet import pb

BOARD_CENTRE = np.array([0.005, 0.005])
BOARD_TOP = 2 * BOARD_HALF_EXTENTS[2]
GRASP_DEPTH = 0.005
CARRY_CLEARANCE = 0.008
"""Height of the ring's underside above the post's top while carried."""
HOVER_CLEARANCE = 0.002
"""Before lowering the ring onto the post the expert holds it this far above the post's top for a
few steps, with the post close under the wrist camera."""
GRASP_ARC = 0.35
"""The expert grasps the rim up to this angle (rad, about 2.4 mm along the rim) either side of
the point away from the post, so that demonstrations hold the ring in the jaw at varied offsets
and show where to put the tool for each (a policy's grasp is never exactly the nominal one)."""
ENCIRCLE_TOLERANCE = RING_RADIUS - RING_TUBE - POST_RADIUS + 0.0005
"""Largest distance of the ring's centre from the post's axis with the post through the hole."""
RESTS_LOW = 0.012
"""The ring's centre must be at most this high above the board at the end."""
PLACE_OFFSET = 0.002
"""The expert lowers the ring with its centre this far from the post's axis towards the jaw (the
hole leaves 3 mm of room around the post), so that the wrist and the finger inside the ring pass
the post with room to spare."""
WRIST_LENGTH = 0.0091
"""From the jaw pivot (the tool tip) to the shaft's end (the wrist's clevis, `urdf/`)."""
SHAFT_CLEARANCE = 0.002
"""The expert lowers the ring until the shaft's end is this high above the post's top, the post
through the ring, and lets it fall down the post: lower, the shaft, leaning towards the RCM,
would touch the post's top edge."""
RELEASE_JAW = 0.6
"""The jaw opening (rad) of the release: wide enough to let go, narrow enough that the finger
inside the ring does not swing into the post."""


@TASKS.register("ring_over_post")
class RingOverPost(Task):
    """Put a ring over a post.

    Task description: a ring (7 mm radius, 3 mm tube) lies flat on a board next to a vertical post
    (2.5 mm radius, 25 mm tall). The PSM grasps the ring's rim on the side away from the post,
    lifts it above the post, carries it over the post, holds it just above the post's top, lowers
    it so the post passes through the hole (until the shaft's end is just above the post's top),
    holds it there, releases it, so that it falls down the post, and withdraws.
    Randomisations: the post's position (±6 mm in x and y); the ring's distance from the post
    (26-34 mm) and direction (±40° around the post's -x side); the expert's grasp point (anywhere
    within ±20° of the rim point away from the post, plus 0.4 mm of noise, for which it corrects),
    grasp depth (±0.7 mm) and speeds (±15%).
    Success conditions: at the end the ring is released, the post passes through it (its centre
    within 3.5 mm of the post's axis) and it rests low on the post (centre at most 12 mm above
    the board).

    The board is foam: the jaw fingers may sink into it (their collisions with it are off).
    """

    name = "ring_over_post"
    instruction = "Grasp the ring, carry it over the post and lower it onto the post."
    max_steps = 90
    surface_height = BOARD_TOP

    def build(self, rng: np.random.Generator) -> None:
        c = self.world.client
        self.board = make_box(
            c, BOARD_HALF_EXTENTS, np.array([*BOARD_CENTRE, BOARD_HALF_EXTENTS[2]]), BOARD_RGBA
        )
        post_xy = BOARD_CENTRE + np.array([0.012, 0.0]) + rng.uniform(-0.006, 0.006, size=2)
        self.post_base = np.array([*post_xy, BOARD_TOP])
        self.post = make_post(c, self.post_base)
        distance = float(rng.uniform(0.026, 0.034))
        direction = np.pi + float(rng.uniform(-0.7, 0.7))
        self.place_ring(post_xy + distance * np.array([np.cos(direction), np.sin(direction)]))

    def place_ring(self, centre_xy: np.ndarray) -> None:
        """Put the ring flat on the board with its centre at `centre_xy`."""
        ring = make_ring(self.world.client, np.array([*centre_xy, BOARD_TOP + RING_TUBE]), 0.0)
        self.attach_object(ring, self.board)

    def post_position(self) -> np.ndarray:
        """World position of the post's bottom centre."""
        position, _ = pb.getBasePositionAndOrientation(self.post, physicsClientId=self.world.client)
        return np.asarray(position) - [0.0, 0.0, POST_HEIGHT / 2]

    def grasp_point(self) -> tuple[np.ndarray, np.ndarray]:
        """World position of the rim point on the side away from the post (on the tube's
        centre line) and the rim's tangent there."""
        ring = self.object_position()
        away = ring[:2] - self.post_position()[:2]
        away /= np.linalg.norm(away)
        rim = np.array([*(ring[:2] + RING_RADIUS * away), ring[2]])
        return rim, np.array([-away[1], away[0], 0.0])

    def expert(self, rng: np.random.Generator) -> WaypointExpert:
        psm = self.world.psm
        centre = self.object_position()
        nominal, _ = self.grasp_point()
        away = nominal[:2] - centre[:2]
        angle = float(np.arctan2(away[1], away[0]) + rng.uniform(-GRASP_ARC, GRASP_ARC))
        radial = np.array([np.cos(angle), np.sin(angle)])
        rim = np.array([*(centre[:2] + RING_RADIUS * radial), nominal[2]])
        rim[:2] += rng.normal(0.0, 0.0004, 2)
        offset = rim[:2] - centre[:2]  # where the jaw sits relative to the ring's centre
        tangent = np.array([-radial[1], radial[0]])
        rotation = top_down_grasp_rotation(tangent, psm.measured_cp()[:3, 0])
        depth = GRASP_DEPTH + float(rng.uniform(-0.0007, 0.0007))
        speed = float(rng.uniform(0.85, 1.15))
        grasp_z = rim[2] + depth
        return WaypointExpert(
            psm,
            [
                Waypoint("approach", pose(rotation, rim + [0, 0, 0.02 + depth]), 1.2, 0.04 * speed),
                Waypoint(
                    "descend", pose(rotation, [*rim[:2], grasp_z]), 1.2, 0.02 * speed, guarded=True
                ),
                Waypoint("close", pose(rotation, [*rim[:2], grasp_z]), -0.2, 0.02, dwell=3),
                *self._placement(rotation, rim[:2], offset, depth, speed),
            ],
            touching=self._touching,
        )

    def expert_from_here(self, rng: np.random.Generator) -> WaypointExpert:
        """With the ring held: lift, carry and lower it for the grasp the jaws really have (the
        tool tip's offset from the ring's centre and its height above it, measured), onto the
        post where it is now; otherwise the whole task from where the ring lies."""
        if not self.grasp.held:
            return self.expert(rng)
        psm = self.world.psm
        tip, ring = psm.measured_cp(), self.object_position()
        offset = tip[:2, 3] - ring[:2]
        speed = float(rng.uniform(0.85, 1.15))
        depth = float(tip[2, 3] - ring[2])
        placement = self._placement(tip[:3, :3], tip[:2, 3], offset, depth, speed)
        return WaypointExpert(
            psm, placement, start=psm.measured_js().position, touching=self._touching
        )

    def _placement(
        self,
        rotation: np.ndarray,
        grasp_xy: np.ndarray,
        offset: np.ndarray,
        depth: float,
        speed: float,
    ) -> list[Waypoint]:
        """From a grasp at `grasp_xy` with the tool tip `offset` `(2,)` beside and `depth` above
        the ring's centre: lift, carry the ring over the post (its centre `PLACE_OFFSET` from the
        post's axis towards the jaw), hover, lower, release, withdraw."""
        post = self.post_position()
        carry_z = post[2] + POST_HEIGHT + CARRY_CLEARANCE + RING_TUBE + depth
        hover_z = carry_z - CARRY_CLEARANCE + HOVER_CLEARANCE
        lower_z = post[2] + POST_HEIGHT - WRIST_LENGTH + SHAFT_CLEARANCE
        over = post[:2] + offset * (1.0 + PLACE_OFFSET / np.linalg.norm(offset))
        return [
            Waypoint("lift", pose(rotation, [*grasp_xy, carry_z]), -0.2, 0.03 * speed),
            Waypoint("carry", pose(rotation, [*over, carry_z]), -0.2, 0.03 * speed),
            Waypoint("hover", pose(rotation, [*over, hover_z]), -0.2, 0.02 * speed, dwell=3),
            Waypoint(
                "lower", pose(rotation, [*over, lower_z]), -0.2, 0.02 * speed, 2, guarded=True
            ),
            Waypoint("release", pose(rotation, [*over, lower_z]), RELEASE_JAW, 0.02, dwell=3),
            Waypoint("withdraw", pose(rotation, [*over, carry_z]), RELEASE_JAW, 0.03 * speed),
            Waypoint("rest", pose(rotation, [*over, carry_z]), RELEASE_JAW, 0.03, dwell=10**6),
        ]

    def _touching(self) -> bool:
        """Whether the instrument touches anything but the ring with its fingers (the post
        where it should not be)."""
        return bool(unintended_contacts(self))

    def _ring_to_post(self) -> float:
        return float(np.linalg.norm(self.goal_offset()[:2]))

    def goal_offset(self) -> np.ndarray:
        """The ring's centre relative to its place lying flat on the board around the post."""
        goal = np.array([*self.post_position()[:2], BOARD_TOP + RING_TUBE])
        return self.object_position() - goal

    def evaluate(self) -> dict[str, bool]:
        released = not self.grasp.held
        encircles = bool(self._ring_to_post() <= ENCIRCLE_TOLERANCE)
        low = bool(self.object_position()[2] - BOARD_TOP <= RESTS_LOW)
        grasped = any(e.kind == "made" for e in self.grasp.events)
        success = bool(released and encircles and low)
        return {
            "success": success,
            "failed": not success,
            "grasped": grasped,
            "released": released,
            "encircles": encircles,
            "rests_low": low,
        }

    def in_transport(self) -> bool:
        lifted = self.object_position()[2] - BOARD_TOP > RING_TUBE + 0.006
        return self.grasp.held and lifted and self._ring_to_post() > 0.01
