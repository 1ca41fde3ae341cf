"""The messages of the dVRK's CRTK topics as plain dataclasses, field for field the ROS 2 types
they stand for (`sensor_msgs/JointState`, `geometry_msgs/PoseStamped`, `crtk_msgs/OperatingState`,
`crtk_msgs/StringStamped`, `std_msgs/Empty`, `std_msgs/String`, `sensor_msgs/Image`). Stamps are
seconds."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

OPERATING_STATES = ("DISABLED", "ENABLED", "PAUSED", "FAULT")
"""`OperatingState.state` values (CRTK)."""
STATE_COMMANDS = ("enable", "disable", "home", "unhome", "pause", "resume")
"""`state_command` strings (CRTK)."""


@dataclass
class Header:
    stamp: float = 0.0
    """Seconds: the sender's clock (the twin's simulated time, a real arm's wall clock)."""
    frame_id: str = ""


def _array(values: object) -> np.ndarray:
    return np.asarray(values, dtype=float).reshape(-1)


@dataclass
class JointState:
    """Joint positions, velocities and efforts `(n,)` each; an empty velocity or effort: unset."""

    header: Header = field(default_factory=Header)
    name: tuple[str, ...] = ()
    position: np.ndarray = field(default_factory=lambda: np.zeros(0))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(0))
    effort: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        self.position, self.velocity = _array(self.position), _array(self.velocity)
        self.effort = _array(self.effort)


def quaternion_of(rotation: np.ndarray) -> np.ndarray:
    """The unit quaternion `(x, y, z, w)` of a rotation matrix `(3, 3)`."""
    m = np.asarray(rotation, dtype=float)
    w = np.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2.0
    x = np.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2.0
    y = np.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2.0
    z = np.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2.0
    x = np.copysign(x, m[2, 1] - m[1, 2])
    y = np.copysign(y, m[0, 2] - m[2, 0])
    z = np.copysign(z, m[1, 0] - m[0, 1])
    q = np.array([x, y, z, w])
    return q / np.linalg.norm(q)


def rotation_of(quaternion: np.ndarray) -> np.ndarray:
    """The rotation matrix `(3, 3)` of a quaternion `(x, y, z, w)` (normalised first)."""
    x, y, z, w = np.asarray(quaternion, dtype=float) / np.linalg.norm(quaternion)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass
class PoseStamped:
    """A pose: `position` `(3,)` in metres and `orientation` a quaternion `(x, y, z, w)`."""

    header: Header = field(default_factory=Header)
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    orientation: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))

    def __post_init__(self) -> None:
        self.position, self.orientation = _array(self.position), _array(self.orientation)

    def matrix(self) -> np.ndarray:
        """The pose as a 4x4 homogeneous transform."""
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = rotation_of(self.orientation), self.position
        return pose

    @classmethod
    def of(cls, pose: np.ndarray, header: Header) -> PoseStamped:
        """The message of a 4x4 homogeneous transform."""
        pose = np.asarray(pose, dtype=float)
        return cls(header, pose[:3, 3].copy(), quaternion_of(pose[:3, :3]))


@dataclass
class OperatingState:
    """CRTK's operating state: `state` one of `OPERATING_STATES`; `is_busy` while a `move_*`
    runs."""

    header: Header = field(default_factory=Header)
    state: str = "DISABLED"
    is_homed: bool = False
    is_busy: bool = False


@dataclass
class StringStamped:
    header: Header = field(default_factory=Header)
    string: str = ""


@dataclass
class Empty:
    pass


@dataclass
class String:
    """`std_msgs/String`."""

    data: str = ""


@dataclass
class Image:
    """An 8-bit RGB image, row-major `height x width x 3` bytes (`encoding` rgb8)."""

    header: Header = field(default_factory=Header)
    height: int = 0
    width: int = 0
    encoding: str = "rgb8"
    data: bytes = b""

    def array(self) -> np.ndarray:
        """The image `(height, width, 3)` uint8; ValueError for another encoding or size."""
        if self.encoding != "rgb8":
            raise ValueError(f"expected an rgb8 image, got encoding {self.encoding!r}")
        if len(self.data) != self.height * self.width * 3:
            raise ValueError(
                f"image of {self.height}x{self.width} rgb8 needs {self.height * self.width * 3} "
                f"bytes, got {len(self.data)}"
            )
        return np.frombuffer(self.data, dtype=np.uint8).reshape(self.height, self.width, 3)

    @classmethod
    def of(cls, image: np.ndarray, header: Header) -> Image:
        image = np.ascontiguousarray(image, dtype=np.uint8)
        return cls(header, image.shape[0], image.shape[1], "rgb8", image.tobytes())


Message = JointState | PoseStamped | OperatingState | StringStamped | Empty | String | Image
