"""`CrtkArm`: `intervene.arm.Arm` over a transport, with the dVRK Python client's semantics. A
getter returns the latest message of its topic and raises `StaleState` when none arrived within
`timeout` seconds; a `move_jp` is done once `operating_state` went busy and back. Commands are
checked before they are sent: a non-finite or wrong-sized one raises `ValueError` and never
reaches the arm."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from bridge.messages import (
    STATE_COMMANDS,
    Empty,
    Header,
    JointState,
    Message,
    OperatingState,
    PoseStamped,
    StringStamped,
)
from bridge.topics import BY_NAME, PSM_TOPICS
from bridge.transport import Transport

TIMEOUT = 0.1
"""Seconds a state message stays fresh (ten of the dVRK's 10 ms periods)."""


class StaleState(RuntimeError):
    """No fresh message on a topic the arm publishes."""


def _command(values: np.ndarray | float, size: int, what: str) -> np.ndarray:
    command = np.asarray(values, dtype=float).reshape(-1)
    if command.shape != (size,):
        raise ValueError(f"{what} needs {size} values, got {command.size}")
    if not np.all(np.isfinite(command)):
        raise ValueError(f"refused a non-finite {what} {command.tolist()}: never sent")
    return command


class _Topics:
    """The latest message of each subscribed topic with its arrival time (`clock`, s)."""

    def __init__(
        self,
        transport: Transport,
        namespace: str,
        timeout: float,
        clock: Callable[[], float],
        on_message: Callable[[str, Message], None] | None,
    ) -> None:
        self.transport, self.namespace, self.timeout = transport, namespace, timeout
        self.clock, self.on_message = clock, on_message
        self.latest: dict[str, tuple[Message, float]] = {}

    def listen(self, name: str, callback: Callable[[Message], None] | None = None) -> None:
        def keep(message: Message) -> None:
            self.latest[name] = (message, self.clock())
            if callback is not None:
                callback(message)
            if self.on_message is not None:
                self.on_message(name, message)

        self.transport.subscribe(BY_NAME[name].under(self.namespace), BY_NAME[name].kind, keep)

    def fresh(self, name: str) -> Message:
        entry = self.latest.get(name)
        if entry is None or self.clock() - entry[1] > self.timeout:
            when = "ever" if entry is None else f"in {self.timeout * 1e3:.0f} ms"
            raise StaleState(f"no {BY_NAME[name].under(self.namespace)} message {when}")
        return entry[0]

    def send(self, name: str, message: Message) -> None:
        self.transport.publish(BY_NAME[name].under(self.namespace), message)


class CrtkJaw:
    """The jaw, a separate CRTK device under `<arm>/jaw/`: one joint."""

    def __init__(self, topics: _Topics) -> None:
        self.topics = topics
        for name in ("jaw/measured_js", "jaw/setpoint_js"):
            topics.listen(name)

    def measured_js(self) -> JointState:
        return self.topics.fresh("jaw/measured_js")  # type: ignore[return-value]

    def setpoint_js(self) -> JointState:
        return self.topics.fresh("jaw/setpoint_js")  # type: ignore[return-value]

    def servo_jp(self, angle: float) -> None:
        self.topics.send("jaw/servo_jp", JointState(position=_command(angle, 1, "jaw angle")))

    def move_jp(self, angle: float) -> None:
        self.topics.send("jaw/move_jp", JointState(position=_command(angle, 1, "jaw angle")))


class CrtkArm:
    """A PSM (real or served) under `namespace` over `transport`."""

    JOINTS = 6

    def __init__(
        self,
        transport: Transport,
        namespace: str = "PSM1",
        timeout: float = TIMEOUT,
        clock: Callable[[], float] = time.monotonic,
        on_message: Callable[[str, Message], None] | None = None,
    ) -> None:
        """`on_message(name, message)` is called with every state message once it is kept (a
        client's tick)."""
        self.namespace = namespace.strip("/")
        self.topics = _Topics(transport, self.namespace, timeout, clock, on_message)
        for name in ("measured_js", "setpoint_js", "measured_cp", "setpoint_cp"):
            self.topics.listen(name)
        self.topics.listen("local/measured_cp")
        self.topics.listen("operating_state", self._state_changed)
        self.jaw = CrtkJaw(self.topics)
        for command in PSM_TOPICS:
            if command.arm == "subscribe":
                transport.advertise(command.under(self.namespace), command.kind)
        self._move: str | None = None
        """The last `move_jp`'s progress: `sent`, `busy`, `done` (None: no move)."""

    def _state_changed(self, message: Message) -> None:
        assert isinstance(message, OperatingState)
        if self._move == "sent" and message.is_busy:
            self._move = "busy"
        elif self._move == "busy" and not message.is_busy:
            self._move = "done"

    # -- queries ---------------------------------------------------------------------------
    def measured_js(self) -> JointState:
        return self.topics.fresh("measured_js")  # type: ignore[return-value]

    def setpoint_js(self) -> JointState:
        return self.topics.fresh("setpoint_js")  # type: ignore[return-value]

    def measured_cp(self) -> np.ndarray:
        """The tool tip's pose in the arm's base frame, 4x4."""
        return self.topics.fresh("measured_cp").matrix()  # type: ignore[union-attr]

    def local_measured_cp(self) -> np.ndarray:
        """The tool tip's pose in the RCM frame, 4x4."""
        return self.topics.fresh("local/measured_cp").matrix()  # type: ignore[union-attr]

    def operating_state(self) -> OperatingState:
        """The last operating state (published on change, so never stale); StaleState if none
        came yet."""
        entry = self.topics.latest.get("operating_state")
        if entry is None:
            raise StaleState(f"no /{self.namespace}/operating_state message ever")
        return entry[0]  # type: ignore[return-value]

    def is_busy(self) -> bool:
        return self.operating_state().is_busy

    @property
    def move_done(self) -> bool:
        """Whether the last `move_jp` has finished (the arm went busy and back)."""
        return self._move == "done"

    def wait_move(self, timeout: float, poll: float = 0.005) -> bool:
        """Wait up to `timeout` s (wall clock) for the last `move_jp` to finish, for a transport
        that delivers from another thread; whether it did."""
        end = time.monotonic() + timeout
        while not self.move_done and time.monotonic() < end:
            time.sleep(poll)
        return self.move_done

    # -- commands --------------------------------------------------------------------------
    def servo_jp(
        self, q: np.ndarray, velocity: np.ndarray | None = None, stamp: float = 0.0
    ) -> None:
        """A direct joint goal `(6,)` with an optional velocity `(6,)`; `stamp` (the arm's
        clock, s) says for when the goal is meant (the served twin moves it along the velocity
        from there; a real dVRK takes it as it comes)."""
        position = _command(q, self.JOINTS, "joint goal")
        speed = np.zeros(0) if velocity is None else _command(velocity, 6, "joint velocity")
        message = JointState(Header(stamp), position=position, velocity=speed)
        self.topics.send("servo_jp", message)

    def move_jp(self, q: np.ndarray) -> None:
        self._move = "sent"
        self.topics.send("move_jp", JointState(position=_command(q, self.JOINTS, "joint goal")))

    def servo_cp(self, pose: np.ndarray) -> None:
        self.topics.send("servo_cp", PoseStamped.of(_pose(pose), Header()))

    def move_cp(self, pose: np.ndarray) -> None:
        self._move = "sent"
        self.topics.send("move_cp", PoseStamped.of(_pose(pose), Header()))

    def hold(self) -> None:
        self.topics.send("hold", Empty())

    def state_command(self, command: str) -> None:
        """`enable`, `disable`, `home`, `unhome`, `pause` or `resume`."""
        if command not in STATE_COMMANDS:
            raise ValueError(
                f"unknown state command {command!r}; valid: {', '.join(STATE_COMMANDS)}"
            )
        self.topics.send("state_command", StringStamped(Header(), command))


def _pose(pose: np.ndarray) -> np.ndarray:
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise ValueError("refused a pose that is not a finite 4x4 transform: never sent")
    return pose
