"""Where the instrument touches the scene and where its joints chatter, at physics resolution
(240 Hz): the audit of an episode that `benchmarks/contact_audit.py` tables and the tests use.

A contact is *unintended* when an instrument link touches anything but the task's object with the
fingers: the shaft on the post, a finger on the vessel. A joint
*chatters* when its measured velocity changes sign at least `CHATTER_SIGN_CHANGES` times within
`CHATTER_WINDOW` physics steps, counting only samples faster than `CHATTER_SPEED`, while its
setpoint moves less than `STILL_SETPOINT` in that window: the arm shakes although nothing commands
it to move.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from scenarios.base import Task
from twin.bullet import pb
from twin.constants import FINGER_LINKS, JOINT_NAMES, SUBSTEPS

CHATTER_WINDOW = SUBSTEPS
"""Physics steps of the window a chatter is counted in (0.1 s)."""
CHATTER_SIGN_CHANGES = 4
CHATTER_SPEED = np.array([0.1, 0.1, 0.005, 0.1, 0.1, 0.1])
"""Measured speeds below this (rad/s; insertion m/s) have no sign for the count: a wrist
wobbling at 0.1 rad/s with a sign change every few physics steps moves under a milliradian."""
STILL_SETPOINT = np.array([1e-4, 1e-4, 1e-5, 1e-4, 1e-4, 1e-4])
"""A setpoint moving less than this within the window (rad; insertion m) is still."""
CLEARANCE_LINKS = ("roll_link", "wrist_pitch_link")
"""The shaft and the wrist's clevis."""
CLEARANCE_RANGE = 0.005
"""How far (m) `clearance` looks; farther than this is clear."""


def unintended_contacts(task: Task) -> list[tuple[str, int]]:
    """The instrument's contacts after the last physics step that are not the fingers on the
    task's object: `(instrument link name, other body id)` each."""
    psm, client = task.world.psm, task.world.client
    names = {index: name for name, index in psm.link_index.items()}
    fingers = {psm.link_index[name] for name in FINGER_LINKS}
    found = []
    for contact in pb.getContactPoints(bodyA=psm.body, physicsClientId=client):
        link, other = contact[3], contact[2]
        if other == task.object and link in fingers:
            continue
        found.append((names.get(link, "base"), other))
    return found


def clearance(task: Task) -> float:
    """The smallest distance (m) now between the shaft or the clevis (`CLEARANCE_LINKS`) and any
    other body, up to `CLEARANCE_RANGE` (negative: penetration)."""
    psm, client = task.world.psm, task.world.client
    links = {psm.link_index[name] for name in CLEARANCE_LINKS}
    nearest = CLEARANCE_RANGE
    for body in range(pb.getNumBodies(physicsClientId=client)):
        other = pb.getBodyUniqueId(body, physicsClientId=client)
        if other == psm.body:
            continue
        for point in pb.getClosestPoints(psm.body, other, CLEARANCE_RANGE, physicsClientId=client):
            if point[3] in links:
                nearest = min(nearest, point[8])
    return nearest


@dataclass
class ContactLog:
    """The audit of one episode: `record()` after every physics step (a world substep hook)
    keeps the unintended contacts, the shaft's and the clevis's `clearance` and the joints' measured
    velocity and setpoint `(6,)`."""

    task: Task
    contacts: list[list[tuple[str, int]]] = field(default_factory=list)
    clearance: list[float] = field(default_factory=list)
    velocity: list[np.ndarray] = field(default_factory=list)
    setpoint: list[np.ndarray] = field(default_factory=list)

    def record(self, _step: int = 0) -> None:
        psm = self.task.world.psm
        self.contacts.append(unintended_contacts(self.task))
        self.clearance.append(clearance(self.task))
        self.velocity.append(psm.measured_js().velocity)
        self.setpoint.append(psm.setpoint_js().position)

    @property
    def contact_steps(self) -> int:
        """Physics steps with at least one unintended contact."""
        return sum(bool(step) for step in self.contacts)

    def touched(self) -> Counter[str]:
        """Physics steps per instrument link in unintended contact."""
        return Counter(link for step in self.contacts for link in {c[0] for c in step})

    def chatter(self) -> np.ndarray:
        """`(N, 6)` bool: whether each joint chatters in the window ending at each physics step."""
        return chatter(np.array(self.velocity), np.array(self.setpoint))

    def chattering_joints(self) -> list[str]:
        """The names of the joints that chatter anywhere in the episode."""
        if not self.velocity:
            return []
        return [JOINT_NAMES[i] for i in np.flatnonzero(self.chatter().any(axis=0))]


def sign_flips(velocity: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """`(N, J)` bool: where a sample faster than `speed` `(J,)` has the opposite sign of the last
    such sample of its joint."""
    signs = np.where(np.abs(velocity) > speed, np.sign(velocity), 0.0)
    flips = np.zeros(signs.shape, dtype=bool)
    last: np.ndarray = np.zeros(signs.shape[1])
    for i, row in enumerate(signs):
        flips[i] = (row != 0.0) & (row == -last)
        last = np.where(row != 0.0, row, last)
    return flips


def windowed(x: np.ndarray, window: int) -> np.ndarray:
    """Sums of `x` `(N, J)` over the `window` samples ending at each sample (fewer at the start)."""
    total = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x]), axis=0)
    ends = np.arange(1, len(x) + 1)
    return total[ends] - total[np.maximum(ends - window, 0)]


def chatter(velocity: np.ndarray, setpoint: np.ndarray) -> np.ndarray:
    """`(N, 6)` bool: a joint chatters in the window ending at a physics step (see the module).
    `velocity` and `setpoint` are `(N, 6)`, one row per physics step."""
    flips = windowed(sign_flips(velocity, CHATTER_SPEED).astype(float), CHATTER_WINDOW)
    n = len(setpoint)
    starts = np.maximum(np.arange(n) - CHATTER_WINDOW + 1, 0)
    spread = np.array([np.ptp(setpoint[s : i + 1], axis=0) for i, s in enumerate(starts)])
    still = spread < STILL_SETPOINT if n else np.zeros((0, 6), dtype=bool)
    return (flips >= CHATTER_SIGN_CHANGES) & still
