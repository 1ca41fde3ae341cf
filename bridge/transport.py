"""How messages travel: a `Transport` publishes a message on a topic name and calls every
subscriber's callback with it. `Loopback` does so in-process and at once (the callbacks run in
the publisher's call, in subscription order), which makes a served twin and a client in one
process advance in lockstep and replay exactly; `bridge.ros2` carries the same over ROS 2.

`make_transport(name)` opens a registered backend: `loopback`, or `ros2` where the extra is
installed."""

from __future__ import annotations

import threading
from collections import defaultdict
from collections.abc import Callable
from typing import Protocol

from bridge.messages import Message

Callback = Callable[[Message], None]


class Transport(Protocol):
    def publish(self, topic: str, message: Message) -> None:
        """Send `message` on the topic named `topic` (a full name, `/PSM1/servo_jp`)."""

    def subscribe(self, topic: str, kind: type, callback: Callback) -> None:
        """Call `callback` with every message of type `kind` published on `topic`."""

    def advertise(self, topic: str, kind: type) -> None:
        """Say that messages of type `kind` will be published on `topic` (over ROS 2 the
        publisher is made now, so that subscribers have matched it by the first message)."""

    def close(self) -> None:
        """Stop delivering; free what the backend holds."""


class Loopback:
    """In-process publish/subscribe: a topic keeps one message type; `publish` delivers to every
    subscriber before it returns (a callback may publish in turn)."""

    def __init__(self) -> None:
        self._subscribers: dict[str, list[Callback]] = defaultdict(list)
        self._kinds: dict[str, type] = {}
        self._lock = threading.RLock()
        self.closed = False

    def _check(self, topic: str, kind: type) -> None:
        known = self._kinds.setdefault(topic, kind)
        if known is not kind:
            raise TypeError(f"{topic} carries {known.__name__}, not {kind.__name__}")

    def publish(self, topic: str, message: Message) -> None:
        with self._lock:
            if self.closed:
                return
            self._check(topic, type(message))
            callbacks = list(self._subscribers[topic])
            for callback in callbacks:
                callback(message)

    def subscribe(self, topic: str, kind: type, callback: Callback) -> None:
        with self._lock:
            self._check(topic, kind)
            self._subscribers[topic].append(callback)

    def advertise(self, topic: str, kind: type) -> None:
        with self._lock:
            self._check(topic, kind)

    def close(self) -> None:
        with self._lock:
            self.closed = True
            self._subscribers.clear()


TRANSPORTS = ("loopback", "ros2")


def make_transport(name: str, node: str = "dvrk_twin") -> Transport:
    """Open the backend `name` (`TRANSPORTS`); `node` names the ROS 2 node."""
    if name == "loopback":
        return Loopback()
    if name == "ros2":
        try:
            from bridge.ros2 import Ros2Transport
        except ImportError as error:
            raise RuntimeError(str(error)) from None
        return Ros2Transport(node)
    raise ValueError(f"unknown transport {name!r}; valid: {', '.join(TRANSPORTS)}")
