"""`twin serve`: the twin published as a dVRK PSM over a `bridge` transport, with the dVRK's topic
names, message types and rates (`bridge.topics`) and both camera views, so that a client written
for the real arm connects to it unchanged.

The scenario runs through the one episode loop (`lab.episode.rollout`) with its driver (the
policy or the scripted expert) until a client commands the arm (`servo_jp`, `move_jp`, `hold`,
a Cartesian goal or a `state_command`): from then on the client drives and the driver is idle,
as a supervisor that preempts a policy on the real arm. The failure's scene effects go on.
Every 10 ms of simulated time the arm's state is published (`measured_js` last), and each
control step's two images at its start; `operating_state` on change, `DISABLED` once the episode
is over. Clock `real` paces the simulated time to the wall clock (time it falls behind by, a
slow render, is not made up in a rush, which would crowd a client's stream); `lockstep` waits
after every state period for the client's `twin/step` (on the loopback the client's callbacks
run inside the publication, so the two advance in lockstep and a seed replays exactly).

A streamed `servo_jp` with a velocity is moved along it at physics resolution for up to 30 ms
from the message's stamp (or its arrival, unstamped): a real controller's feed-forward
between the client's 10 ms messages; then held.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bridge.messages import (
    Header,
    Image,
    JointState,
    Message,
    OperatingState,
    PoseStamped,
    StringStamped,
)
from bridge.topics import BY_NAME, CAMERA_TOPICS, PSM_TOPICS, STATE_PERIOD, STEP
from bridge.transport import Transport
from lab.crtk.config import ServeConfig, check_clock
from lab.episode import Driver, Frame, Handover, Tick
from lab.settings import EncoderSettings, settings_of
from scenarios import Scenario
from twin.constants import CAMERA_NAMES, JAW_JOINT_NAMES, JOINT_NAMES, PHYSICS_HZ

STEP_TIMEOUT = 60.0
"""Seconds a lockstep twin waits for the client's next `twin/step` before it stops."""
RESEND = 0.2
"""Seconds a lockstep twin waits for `twin/step` before it publishes its state again (a client
that is still discovering the topics missed it)."""
STATES = {
    "enable": "ENABLED",
    "home": "ENABLED",
    "unhome": "ENABLED",
    "resume": "ENABLED",
    "disable": "DISABLED",
    "pause": "PAUSED",
}
"""The served arm's operating state after each `state_command`."""
STREAM_HOLD = 0.03
"""Seconds a streamed `servo_jp` is moved along its velocity from its stamp before the arm holds:
the dVRK's 30 ms watchdog (a client's sample may be a period old when sent, and the next is due
a period later, at physics resolution up to 1.25 of one)."""


def _keep() -> None:
    """The client drives: its commands are applied before every physics step."""


@dataclass
class Served:
    """What the served episode's client did: when (s) and by what it took over, the commands
    it sent and those refused (non-finite or malformed)."""

    takeover_s: float | None = None
    takeover_by: str | None = None
    commands: int = 0
    refused: int = 0
    behind_s: float = 0.0
    """Clock `real`: wall-clock seconds the twin fell behind (and did not make up)."""


class ServedTwin(Driver):
    """A `Driver` that drives with `driver` until a client commands, and publishes the twin
    over `transport` under `namespace` (`PSM1`) at physics resolution."""

    def __init__(
        self,
        transport: Transport,
        driver: Driver,
        namespace: str = "PSM1",
        clock: str = "real",
        cameras: dict[str, str] | None = None,
        step_timeout: float = STEP_TIMEOUT,
        stop: Callable[[], bool] | None = None,
    ) -> None:
        check_clock(clock)
        self.transport, self.driver, self.clock = transport, driver, clock
        self.namespace = namespace.strip("/")
        self.cameras = cameras or CAMERA_TOPICS
        self.step_timeout, self.stop = step_timeout, stop
        self.inbox: deque[tuple[str, Message]] = deque()
        self.steps = threading.Semaphore(0)
        for t in PSM_TOPICS:
            if t.arm == "subscribe":
                transport.subscribe(t.under(self.namespace), t.kind, self._receive(t.name))
            else:
                transport.advertise(t.under(self.namespace), t.kind)
        for name in self.cameras.values():
            transport.advertise(name, Image)
        transport.subscribe(STEP.under(self.namespace), STEP.kind, lambda _m: self.steps.release())

    def _receive(self, name: str):  # type: ignore[no-untyped-def]
        return lambda message: self.inbox.append((name, message))

    def _topic(self, name: str) -> str:
        return BY_NAME[name].under(self.namespace)

    def reset(self, scenario: Scenario) -> None:
        assert scenario.world is not None
        self.driver.reset(scenario)
        self.world, self.psm = scenario.world, scenario.world.psm
        self.record = Served()
        self.client = False
        self.state = "ENABLED"
        self.sent: tuple[bool, str] | None = None
        """The operating state last published (busy, state)."""
        self.physics = self.periods = 0
        self.images: dict[str, Image] = {}
        """This control step's images, as sent."""
        self.stream: tuple[np.ndarray, np.ndarray, float] | None = None
        """The last streamed servo_jp: position, velocity, the time (s) it is meant for."""
        self.wall_start = time.monotonic()
        self.world.command_hooks.append(self._apply)
        self.world.substep_hooks.append(self._physics_step)
        self._publish_state(force=True)

    @property
    def now(self) -> float:
        """Simulated seconds since the episode's start, at physics resolution."""
        return self.physics / PHYSICS_HZ

    def command(self, scenario: Scenario, frame: Frame) -> np.ndarray | Tick | Handover:
        header = Header(self.now, "camera")
        self.images = {
            view: Image.of(frame.observation[f"observation.images.{view}"], header)
            for view in CAMERA_NAMES
        }
        self._publish_images()
        if self.client or self.state != "ENABLED":
            return _keep
        return self.driver.command(scenario, frame)

    def limit(self, scenario: Scenario) -> int:
        """The task's limit, or now once `stop()` says so."""
        stopped = self.stop is not None and self.stop()
        return scenario.steps if stopped else scenario.task.max_steps

    # -- the client's commands, before every physics step -----------------------------------
    def _apply(self, _substep: int) -> None:
        while self.inbox:
            name, message = self.inbox.popleft()
            try:
                self._execute(name, message)
                self.record.commands += 1
            except ValueError:  # CommandError: non-finite or malformed, it never reaches the arm
                self.record.refused += 1
        if self.stream is not None:  # the setpoint of the coming physics step
            position, velocity, since = self.stream
            elapsed = max((self.physics + 1) / PHYSICS_HZ - since, 0.0)
            if elapsed < STREAM_HOLD:
                self.psm.servo_jp(position + velocity * elapsed, velocity)
            else:
                self.psm.servo_jp(position + velocity * STREAM_HOLD)
                self.stream = None

    def _take_over(self, name: str) -> None:
        if not self.client:
            self.client = True
            self.record.takeover_s, self.record.takeover_by = self.now, name

    def _execute(self, name: str, message: Message) -> None:
        if name == "state_command":
            assert isinstance(message, StringStamped)
            self._state_command(message.string)
            self._take_over(name)
            return
        if self.state != "ENABLED":
            return  # the dVRK ignores motion commands unless enabled
        self._move(name, message)
        self._take_over(name)  # a refused command (it raised) takes nothing over

    def _move(self, name: str, message: Message) -> None:
        self.stream = None
        psm = self.psm
        if name == "hold":
            psm.hold()
        elif name == "servo_jp":
            assert isinstance(message, JointState)
            velocity = message.velocity if message.velocity.size else None
            psm.servo_jp(message.position, velocity)
            if velocity is not None:  # from the message's stamp, or from its arrival
                stamp = message.header.stamp
                since = stamp if 0 < stamp <= self.now + STATE_PERIOD else self.now
                self.stream = (message.position.copy(), velocity.copy(), since)
        elif name == "move_jp":
            assert isinstance(message, JointState)
            psm.move_jp(message.position)
        elif name in ("servo_cp", "move_cp"):
            assert isinstance(message, PoseStamped)
            (psm.servo_cp if name == "servo_cp" else psm.move_cp)(message.matrix())
        elif name == "jaw/servo_jp":
            assert isinstance(message, JointState)
            psm.jaw.servo_jp(float(_one(message.position)))
        elif name == "jaw/move_jp":
            assert isinstance(message, JointState)
            psm.jaw.move_jp(float(_one(message.position)))

    def _state_command(self, command: str) -> None:
        """The state `STATES` names (held unless ENABLED); anything else is refused."""
        if command not in STATES:
            raise ValueError(f"unknown state command {command!r}")
        if STATES[command] != "ENABLED":
            self.psm.hold()
        self.state = STATES[command]

    # -- publishing, after every physics step ------------------------------------------------
    def _publish_images(self) -> None:
        for view, image in self.images.items():
            self.transport.publish(self.cameras[view], image)

    def _physics_step(self, _step: int) -> None:
        self.physics += 1
        periods = math.floor(self.now / STATE_PERIOD + 1e-9)
        if periods > self.periods:
            self.periods = periods
            self._publish_state()
            self._pace()

    def _publish_state(self, force: bool = False) -> None:
        psm, header = self.psm, Header(self.now)
        busy = psm.is_busy() or psm.jaw.is_busy()
        if force or (busy, self.state) != self.sent:
            self._publish_operating(busy)
        measured, setpoint = psm.measured_js(), psm.setpoint_js()
        jaw, jaw_setpoint = psm.jaw.measured_js(), psm.jaw.setpoint_js()
        rcm, world = Header(self.now, "rcm"), Header(self.now, "world")
        setpoint_pose = self.world.world_from_rcm @ psm.kinematics.fk(setpoint.position)
        send = self.transport.publish
        send(self._topic("setpoint_js"), _joints(header, JOINT_NAMES, setpoint))
        send(self._topic("measured_cp"), PoseStamped.of(psm.measured_cp(), world))
        send(self._topic("setpoint_cp"), PoseStamped.of(setpoint_pose, world))
        send(self._topic("local/measured_cp"), PoseStamped.of(psm.local_measured_cp(), rcm))
        send(self._topic("jaw/measured_js"), _joints(header, JAW_JOINT_NAMES[:1], jaw))
        send(self._topic("jaw/setpoint_js"), _joints(header, JAW_JOINT_NAMES[:1], jaw_setpoint))
        send(self._topic("measured_js"), _joints(header, JOINT_NAMES, measured))

    def _pace(self) -> None:
        if self.clock == "real":  # behind the wall clock (a slow render): no rush to catch up
            ahead = self.wall_start + self.now - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
            elif ahead < -STATE_PERIOD:
                self.wall_start -= ahead
                self.record.behind_s += -ahead
            return
        waited = 0.0
        while not self.steps.acquire(timeout=RESEND):
            waited += RESEND
            if waited >= self.step_timeout:
                raise TimeoutError(
                    f"no {STEP.under(self.namespace)} from a client in {self.step_timeout:.0f} "
                    "s: the lockstep twin stopped"
                )
            self._publish_images()  # a client that connected late gets them
            self._publish_state(force=True)

    def _publish_operating(self, busy: bool) -> None:
        self.sent = (busy, self.state)
        state = OperatingState(Header(self.now), self.state, True, busy)
        self.transport.publish(self._topic("operating_state"), state)

    def finish(self) -> None:
        """The episode is over: `DISABLED`, the arm holds."""
        self.state = "DISABLED"
        self.psm.hold()
        self._publish_operating(False)


def _one(values: np.ndarray) -> float:
    if values.size != 1:
        raise ValueError(f"the jaw takes one angle, got {values.size}")
    return float(values[0])


def _joints(header: Header, names: tuple[str, ...], state) -> JointState:  # type: ignore[no-untyped-def]
    return JointState(header, tuple(names), state.position, state.velocity, state.effort)


def serve_episode(
    config: ServeConfig, transport: Transport, stop: Callable[[], bool] | None = None
) -> dict:
    """Serve one episode of `config.scenario` (ending early once `stop()` says so); what it
    did: the task's flags, the failure's onset and the client's take-over."""
    from lab.episode import ExpertDriver, rollout

    encoder = None
    driver: Driver = ExpertDriver()
    if config.policy != "expert":
        from lab.closed_loop.config import RunConfig, build_parts

        run = RunConfig(
            scenario=config.scenario,
            policy=config.policy,
            policy_dir=config.policy_dir,
            **settings_of(config, EncoderSettings),
        )
        parts = build_parts(run)
        encoder, driver = parts.encoder, parts.driver
    scenario = Scenario(config.scenario)
    twin = ServedTwin(transport, driver, config.namespace, config.clock, stop=stop)
    try:
        outcome = rollout(scenario, config.seed, twin, encoder=encoder)
        twin.finish()
    finally:
        scenario.close()
    return {
        "scenario": str(scenario.name),
        "seed": config.seed,
        "failure_onset_step": outcome.failure_onset,
        "client_took_over_s": twin.record.takeover_s,
        "client_took_over_by": twin.record.takeover_by,
        "client_commands": twin.record.commands,
        "client_commands_refused": twin.record.refused,
        "behind_real_time_s": round(twin.record.behind_s, 3),
        "flags": outcome.flags,
    }
