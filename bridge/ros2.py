"""The ROS 2 backend of `bridge.transport` (the `ros2` extra: rclpy and the standard message
packages from the registry's `ros-*` wheels). One node; its executor spins in a daemon thread, so
callbacks run there. Messages are converted field for field to `sensor_msgs`, `geometry_msgs`,
`std_msgs` and, where a ROS workspace provides the package, `crtk_msgs`; without it the topics
that need it (`operating_state`, `state_command`) are not carried, said once on stderr."""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from bridge.messages import (
    Empty,
    Header,
    Image,
    JointState,
    Message,
    OperatingState,
    PoseStamped,
    String,
    StringStamped,
)

try:
    import rclpy
    from geometry_msgs.msg import PoseStamped as RosPose
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image as RosImage
    from sensor_msgs.msg import JointState as RosJointState
    from std_msgs.msg import Empty as RosEmpty
    from std_msgs.msg import String as RosString
except ImportError as error:  # pragma: no cover  (the extra is not installed)
    raise ImportError(
        f"the ros2 transport needs the extra: pip install -e '.[ros2]' ({error})"
    ) from None

try:  # from a ROS workspace (no wheel provides it)
    from crtk_msgs.msg import OperatingState as RosOperatingState
    from crtk_msgs.msg import StringStamped as RosStringStamped
except ImportError:
    RosOperatingState = RosStringStamped = None


def _stamp(ros_header: Any, header: Header) -> None:
    seconds = int(np.floor(header.stamp))
    ros_header.stamp.sec = seconds
    ros_header.stamp.nanosec = int(round((header.stamp - seconds) * 1e9)) % 1_000_000_000
    ros_header.frame_id = header.frame_id


def _header(ros_header: Any) -> Header:
    return Header(ros_header.stamp.sec + ros_header.stamp.nanosec * 1e-9, ros_header.frame_id)


def _to_joint_state(m: JointState) -> Any:
    ros = RosJointState()
    _stamp(ros.header, m.header)
    ros.name = list(m.name)
    ros.position, ros.velocity, ros.effort = (
        a.tolist() for a in (m.position, m.velocity, m.effort)
    )
    return ros


def _from_joint_state(ros: Any) -> JointState:
    arrays = (np.array(ros.position), np.array(ros.velocity), np.array(ros.effort))
    return JointState(_header(ros.header), tuple(ros.name), *arrays)


def _to_pose(m: PoseStamped) -> Any:
    ros = RosPose()
    _stamp(ros.header, m.header)
    p, q = ros.pose.position, ros.pose.orientation
    p.x, p.y, p.z = (float(v) for v in m.position)
    q.x, q.y, q.z, q.w = (float(v) for v in m.orientation)
    return ros


def _from_pose(ros: Any) -> PoseStamped:
    p, q = ros.pose.position, ros.pose.orientation
    return PoseStamped(
        _header(ros.header), np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])
    )


def _to_image(m: Image) -> Any:
    ros = RosImage()
    _stamp(ros.header, m.header)
    ros.height, ros.width, ros.encoding = m.height, m.width, m.encoding
    ros.is_bigendian, ros.step, ros.data = 0, m.width * 3, m.data
    return ros


def _from_image(ros: Any) -> Image:
    return Image(_header(ros.header), ros.height, ros.width, ros.encoding, bytes(ros.data))


def _to_operating_state(m: OperatingState) -> Any:
    ros = RosOperatingState()
    _stamp(ros.header, m.header)
    ros.state, ros.is_homed, ros.is_busy = m.state, m.is_homed, m.is_busy
    return ros


def _from_operating_state(ros: Any) -> OperatingState:
    return OperatingState(_header(ros.header), ros.state, bool(ros.is_homed), bool(ros.is_busy))


def _to_string(m: StringStamped) -> Any:
    ros = RosStringStamped()
    _stamp(ros.header, m.header)
    ros.string = m.string
    return ros


def _from_string(ros: Any) -> StringStamped:
    return StringStamped(_header(ros.header), ros.string)


CONVERSIONS: dict[type, tuple[Any, Callable[[Any], Any], Callable[[Any], Any]]] = {
    JointState: (RosJointState, _to_joint_state, _from_joint_state),
    PoseStamped: (RosPose, _to_pose, _from_pose),
    Image: (RosImage, _to_image, _from_image),
    Empty: (RosEmpty, lambda _m: RosEmpty(), lambda _r: Empty()),
    String: (RosString, lambda m: RosString(data=m.data), lambda r: String(r.data)),
}
"""Message type -> (ROS type, to ROS, from ROS)."""
if RosOperatingState is not None:
    CONVERSIONS[OperatingState] = (RosOperatingState, _to_operating_state, _from_operating_state)
    CONVERSIONS[StringStamped] = (RosStringStamped, _to_string, _from_string)

QUEUE = 10
"""The publishers' and subscriptions' history depth (reliable, volatile: ROS 2's default)."""


class Ros2Transport:
    """`bridge.transport.Transport` over one rclpy node named `node`."""

    def __init__(self, node: str) -> None:
        if not rclpy.ok():
            rclpy.init()
        self.node = rclpy.create_node(node)
        self.publishers: dict[str, Any] = {}
        self.subscriptions: list[Any] = []
        self.skipped: set[str] = set()
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001  (shut down under the spin)
            return

    def _carried(self, topic: str, kind: type) -> bool:
        if kind in CONVERSIONS:
            return True
        if topic not in self.skipped:
            self.skipped.add(topic)
            print(
                f"ros2: {topic} ({kind.__name__}) needs crtk_msgs from a ROS workspace; not "
                "carried",
                file=sys.stderr,
            )
        return False

    def advertise(self, topic: str, kind: type) -> None:
        if topic not in self.publishers and self._carried(topic, kind):
            ros_type = CONVERSIONS[kind][0]
            self.publishers[topic] = self.node.create_publisher(ros_type, topic, QUEUE)

    def publish(self, topic: str, message: Message) -> None:
        kind = type(message)
        self.advertise(topic, kind)
        if topic in self.publishers:
            self.publishers[topic].publish(CONVERSIONS[kind][1](message))

    def subscribe(self, topic: str, kind: type, callback: Callable[[Message], None]) -> None:
        if not self._carried(topic, kind):
            return
        ros_type, _, from_ros = CONVERSIONS[kind]
        subscription = self.node.create_subscription(
            ros_type, topic, lambda ros: callback(from_ros(ros)), QUEUE
        )
        self.subscriptions.append(subscription)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.thread.join(timeout=1.0)
