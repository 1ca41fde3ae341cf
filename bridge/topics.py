"""The dVRK 2.x PSM's CRTK topics as data: name (under the arm's namespace, e.g. `/PSM1/`),
message type, who publishes, and the period. Read off the dVRK 2.x API pages and change log
(`*_cp` are `PoseStamped` since 2.2.0) and the CRTK Robot API; there is no `interpolate_*` on
the real arm.

The served twin (`twin serve`) publishes and listens to exactly these, and two camera topics;
`STEP` is the twin's one topic of its own (lockstep: advance one state period)."""

from __future__ import annotations

from dataclasses import dataclass

from bridge.messages import (
    Empty,
    Image,
    JointState,
    OperatingState,
    PoseStamped,
    String,
    StringStamped,
)

STATE_PERIOD = 0.01
"""Seconds between the arm's state messages (the dVRK publishes every 10 ms)."""


@dataclass(frozen=True)
class Topic:
    """One topic: `arm` publishes (`"publish"`) or listens (`"subscribe"`; empty: not the
    arm's); `period` seconds between messages (None: on change, or whenever a client sends)."""

    name: str
    kind: type
    arm: str
    period: float | None = None

    def under(self, namespace: str) -> str:
        """The full name under `namespace` (`/PSM1` -> `/PSM1/measured_js`)."""
        return f"/{namespace.strip('/')}/{self.name}"


PSM_TOPICS: tuple[Topic, ...] = (
    Topic("measured_js", JointState, "publish", STATE_PERIOD),
    Topic("setpoint_js", JointState, "publish", STATE_PERIOD),
    Topic("measured_cp", PoseStamped, "publish", STATE_PERIOD),
    Topic("setpoint_cp", PoseStamped, "publish", STATE_PERIOD),
    Topic("local/measured_cp", PoseStamped, "publish", STATE_PERIOD),
    Topic("jaw/measured_js", JointState, "publish", STATE_PERIOD),
    Topic("jaw/setpoint_js", JointState, "publish", STATE_PERIOD),
    Topic("operating_state", OperatingState, "publish"),
    Topic("state_command", StringStamped, "subscribe"),
    Topic("servo_jp", JointState, "subscribe"),
    Topic("move_jp", JointState, "subscribe"),
    Topic("servo_cp", PoseStamped, "subscribe"),
    Topic("move_cp", PoseStamped, "subscribe"),
    Topic("hold", Empty, "subscribe"),
    Topic("jaw/servo_jp", JointState, "subscribe"),
    Topic("jaw/move_jp", JointState, "subscribe"),
)
BY_NAME = {t.name: t for t in PSM_TOPICS}

IMAGE_PERIOD = 0.1
"""Seconds between camera images (the policies' 10 Hz)."""
CAMERA_TOPICS = {
    "fixed": "/camera/fixed/image_raw",
    "wrist": "/camera/wrist/image_raw",
}
"""The served twin's two views (`sensor_msgs/Image`, rgb8); a real setup names its own."""
IMAGE = Topic("image_raw", Image, "publish", IMAGE_PERIOD)
STEP = Topic("twin/step", Empty, "subscribe")
"""Lockstep only, the twin's own: each message advances the served twin one state period."""
SUPERVISOR = Topic("supervisor/mode", String, "")
"""Published by `twin watch`, not the arm: the supervisor's mode (`nominal`, `alarm`,
`intervening`, `paused`, ...) at every tick, for a policy node to stop on."""


def topic(name: str) -> Topic:
    """The PSM topic `name`; ValueError listing the valid ones."""
    if name not in BY_NAME:
        raise ValueError(f"unknown CRTK topic {name!r}; valid: {', '.join(BY_NAME)}")
    return BY_NAME[name]
