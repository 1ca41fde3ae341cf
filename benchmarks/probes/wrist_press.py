"""Does a wrist pressed against a fixed post come to rest, and does its joint chatter, for a
given friction of the shaft and the clevis (`twin.constants.LINK_FRICTION`)? The arm at home,
a 4 mm post beside the wrist; the arm yaws or pitches the clevis into it by `--press` and holds
that setpoint for 1 s. Per friction and press: the chattering joints (`scenarios.contact`) and
whether the arm is at rest at the end (`intervene.motion.rest_index`).

    .venv/bin/python benchmarks/probes/wrist_press.py [--press 0.004]
"""

from __future__ import annotations

import argparse

import numpy as np

from intervene.motion import rest_index
from scenarios.contact import CLEARANCE_LINKS, chatter
from twin.bullet import pb
from twin.constants import HOME_JOINTS, JOINT_NAMES, PHYSICS_HZ, SUBSTEPS
from twin.world import World

FRICTIONS = {"0.5 (PyBullet's default)": (0.5, False), "0.05, friction anchor": (0.05, True)}
FRICTIONS["0 (the twin's)"] = (0.0, False)
PRESSES = [(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0), (0, 0.5), (1, 0.5)]
"""(joint: yaw 0 or pitch 1, direction and share of the press) of each try."""
POST_RADIUS = 0.002
CLEVIS_LINK = "wrist_pitch_link"
GAP = 0.0005
"""The post is placed this far (m) from the clevis, in the direction the press moves it."""


def clevis_at(world: World, q: np.ndarray, link: int) -> np.ndarray:
    """The clevis's world position `(3,)` with the joints at `q`, left there."""
    psm, c = world.psm, world.client
    for index, value in zip(psm.joint_indices, q, strict=True):
        pb.resetJointState(psm.body, index, float(value), physicsClientId=c)
    return np.array(pb.getLinkState(psm.body, link, physicsClientId=c)[0])


def press(friction: float, anchor: bool, joint: int, share: float, depth: float) -> tuple:
    """Chattering joints and whether the arm rests in the last second of one press."""
    world = World(0)
    psm, c = world.psm, world.client
    for link in CLEARANCE_LINKS:  # the shaft and the clevis
        pb.changeDynamics(
            psm.body,
            psm.link_index[link],
            lateralFriction=friction,
            frictionAnchor=anchor,
            physicsClientId=c,
        )
    clevis_link = psm.link_index[CLEVIS_LINK]
    goal = HOME_JOINTS.copy()
    goal[joint] += np.sign(share) * 0.01
    after = clevis_at(world, goal, clevis_link)
    before = clevis_at(world, HOME_JOINTS, clevis_link)  # and back home
    direction = (after - before) / np.linalg.norm(after - before)
    centre = before + direction * 0.02
    shape = pb.createCollisionShape(
        pb.GEOM_CYLINDER, radius=POST_RADIUS, height=0.02, physicsClientId=c
    )
    post = pb.createMultiBody(0.0, shape, -1, centre.tolist(), physicsClientId=c)
    gap = min(
        point[8]
        for point in pb.getClosestPoints(psm.body, post, 0.05, physicsClientId=c)
        if point[3] == clevis_link
    )
    centre -= direction * (gap - GAP)
    pb.resetBasePositionAndOrientation(post, centre.tolist(), [0, 0, 0, 1], physicsClientId=c)
    travel = GAP + abs(share) * depth
    goal[joint] = HOME_JOINTS[joint] + 0.01 * np.sign(share) * travel / np.linalg.norm(
        after - before
    )
    velocity, setpoint, touching = [], [], []

    def record(_step: int) -> None:
        velocity.append(psm.measured_js().velocity)
        touching.append(bool(pb.getContactPoints(psm.body, post, physicsClientId=c)))
        setpoint.append(psm.setpoint_js().position)

    world.substep_hooks.append(record)
    psm.move_jp(goal)
    while psm.is_busy():
        world.step()
    start = len(velocity)
    for _ in range(10):  # 1 s holding the setpoint
        world.step()
    world.close()
    held = np.array(velocity[start:])
    found = chatter(np.array(velocity), np.array(setpoint))[start:].any(axis=0)
    joints = [JOINT_NAMES[i] for i in np.flatnonzero(found)]
    rest = rest_index(held[-2 * SUBSTEPS :], PHYSICS_HZ)
    pressed = float(np.mean(touching[start:]))
    return joints, rest is not None, float(np.abs(held[-SUBSTEPS:]).max()), pressed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--press", type=float, default=0.004, help="m past the post's surface")
    args = parser.parse_args()
    print(
        "| friction | press | in contact, share of the hold | chattering joints | at rest "
        "| largest joint speed, last 0.1 s |"
    )
    print("|---|---|---|---|---|---|")
    for name, (friction, anchor) in FRICTIONS.items():
        for joint, share in PRESSES:
            joints, rest, speed, pressed = press(friction, anchor, joint, share, args.press)
            print(
                f"| {name} | {'yaw' if joint == 0 else 'pitch'} {share:+.1f} | {pressed:.2f} | "
                f"{', '.join(joints) or '-'} | {'yes' if rest else 'no'} | {speed:.4f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
