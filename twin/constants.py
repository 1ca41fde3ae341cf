"""Fixed facts of the twin: PSM joint names and limits, rates, observation keys.

Limits come from `shared/reference/dvrk_psm.md` (the dVRK's `psm.json` and the large needle
driver's tool file); the jerk limits are the twin's own addition (see `JERK_LIMITS`).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

import numpy as np

PSM_URDF: Path = Path(str(files("urdf").joinpath("dvrk_psm/psm.urdf")))

JOINT_NAMES: tuple[str, ...] = (
    "yaw",
    "pitch",
    "insertion",
    "roll",
    "wrist_pitch",
    "wrist_yaw",
)
"""The six arm joints in chain order (dVRK 2.x names)."""

JAW_JOINT_NAMES: tuple[str, str] = ("jaw_left", "jaw_right")
"""The two jaw fingers; each turns by half the jaw opening angle."""

TOOL_TIP_LINK = "tool_tip_link"
RCM_LINK = "rcm"
SHAFT_LINK = "roll_link"
FINGER_LINKS: tuple[str, str] = ("jaw_left_link", "jaw_right_link")
LINK_FRICTION = {"roll_link": 0.0, "wrist_pitch_link": 0.0, **dict.fromkeys(FINGER_LINKS, 0.2)}
"""Lateral friction of the instrument's links that touch the scene (PyBullet's default is 0.5):
the shaft and the clevis, polished steel, slide without friction, and the fingers, which a grasp
holds by a constraint, not by friction, have 0.2. With more these light links stick and slip
against what they touch (the clevis sliding on the post, a finger on a ring it pins to the board)
and the wrist joints chatter and never come to rest (`docs/results/contact.md`)."""

DEG = np.pi / 180.0

JOINT_LOWER = np.array([-1.588, -0.925, 0.0, -4.538, -1.396, -1.396])
JOINT_UPPER = np.array([1.588, 0.925, 0.240, 4.538, 1.396, 1.396])
JAW_LOWER, JAW_UPPER = -40.0 * DEG, 80.0 * DEG

VELOCITY_LIMITS = np.array([90 * DEG, 90 * DEG, 0.2, 1080 * DEG, 1080 * DEG, 1080 * DEG])
"""Max joint speed of the dVRK's `move_*` (rad/s, insertion m/s)."""
ACCELERATION_LIMITS = np.array([90 * DEG, 90 * DEG, 0.2, 720 * DEG, 720 * DEG, 720 * DEG])
"""Max joint acceleration of the dVRK's `move_*` (rad/s^2, insertion m/s^2)."""
JERK_LIMITS = 4.0 * ACCELERATION_LIMITS
"""The twin's jerk limit: full acceleration is reached in 0.25 s (rad/s^3, insertion m/s^3)."""
JAW_VELOCITY_LIMIT, JAW_ACCELERATION_LIMIT = 1080 * DEG, 720 * DEG
JAW_JERK_LIMIT = 4.0 * JAW_ACCELERATION_LIMIT

TRACKING_TOLERANCE = np.array([0.5, 0.5, 0.05, 0.6, 0.6, 0.6])
"""How far a joint may be measured off its setpoint before the dVRK's PID turns the arm off
(`p_measured_setpoint_tolerance` of sawIntuitiveResearchKit's
`share/pid/sawControllersPID-PSM.json`: yaw and pitch 0.5 rad, insertion 0.05 m, the wrist's
actuators 0.6 rad, here its joints)."""

EFFORT_LIMITS = np.array([4.97, 4.97, 14.81, 0.33, 0.25, 0.20])
"""The dVRK's ftmax per joint (N*m, insertion N)."""
JAW_EFFORT_LIMIT = 0.16

PHYSICS_HZ = 240
CONTROL_PERIOD = 0.1
SUBSTEPS = round(CONTROL_PERIOD * PHYSICS_HZ)
"""Physics steps per control period (24)."""

RCM_POSITION_WORLD = np.array([0.0, 0.0, 0.15])
"""The RCM sits 150 mm above the work surface (z = 0), axes aligned with the world's: at zero
yaw and pitch the instrument points straight down."""

HOME_JOINTS = np.array([0.0, 0.0, 0.12, 0.0, 0.0, 0.0])
"""Start pose: the tool tip 36.5 mm above the surface, straight below the RCM."""

IMAGE_SIZE = 224
CAMERA_NAMES: tuple[str, str] = ("fixed", "wrist")

OBS_IMAGE_FIXED = "observation.images.fixed"
OBS_IMAGE_WRIST = "observation.images.wrist"
OBS_STATE = "observation.state"
ACTION = "action"
