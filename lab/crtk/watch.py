"""`twin watch`: the monitor (encoder, VAE, world model, the calibrated threshold) and the
supervisor with its interventions beside any CRTK arm and two image topics: the served twin
(`twin serve`) or a real dVRK. It writes the run folder of `twin run` (`lab.closed_loop.folder`).

A tick runs once per state period (100 Hz on the dVRK: on every `measured_js` with clock
`real`; in lockstep once all of a period's messages, and the images of its control step, are
in, in whatever order the transport delivered them): the arm's state is logged; when both views
have a newer image the monitor scores; a verdict is delivered; the intervention, once engaged,
streams `servo_jp` (the motion's position and velocity for the tick, ruckig at the state period)
or sends `hold`; the supervisor's mode goes out on `<arm>/supervisor/mode`, for the policy's node
to stop on. The action of step t is read off the arm as its setpoint when frame t+1 arrives
(the policy's goal for the period, reached by then), so step t is scored one control period
later than in `twin run`, which knows the goal as it is sent.

The supervision core (`intervene.supervision`) runs on the arm's clock, its message stamps.
Clock `real`: the verdict acts when computed and its latency is measured (the watchdog alarms
when it exceeds the budget). Clock `lockstep` (the served twin waits for `twin/step`, sent at
the end of every tick): the verdict lands `latency` simulated seconds after the frame, as in
`twin run`. A failing monitor, stale arm state, camera silence, frozen images (`FrozenViews`) or
a joint measured off its setpoint beyond the dVRK's tolerance (`lab.episode.TRACKING`) raise the
watchdog's alarm; stale state sends `hold` at once (a real arm's own
stop), the intervention resumes from the state when it comes back.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from bridge.arm import CrtkArm, StaleState
from bridge.messages import Empty, Image, JointState, Message, String
from bridge.topics import STATE_PERIOD, STEP, SUPERVISOR
from bridge.transport import Transport
from intervene.controllers import Hold, JointSample
from intervene.guard import GuardedIntervention
from intervene.interventions import MotionSettings
from intervene.motion import MotionLog
from intervene.supervision import Supervision
from intervene.supervisor import WATCHDOG, FrozenViews, Mode
from lab.closed_loop.config import RunParts
from lab.closed_loop.folder import annotate
from lab.closed_loop.record import PSM_LIMITS, RunRecord
from lab.closed_loop.supervised import score_step
from lab.crtk.config import WatchConfig
from lab.episode import TRACKING
from monitor.calibration import JOINT_VIEW
from twin.constants import (
    CAMERA_NAMES,
    IMAGE_SIZE,
    OBS_IMAGE_FIXED,
    OBS_IMAGE_WRIST,
    PHYSICS_HZ,
    SUBSTEPS,
)

READS = ("measured_js", "setpoint_js", "measured_cp", "jaw/setpoint_js")
"""The arm's topics every tick reads."""
AFTER = 1.0
"""Seconds the watch goes on recording once the intervention's final state is entered."""
ALIVE_TIMEOUT = 0.5
"""Wall-clock seconds without `measured_js` before a watch on another thread's transport stops
the arm (clock `real`)."""
SILENT = 5.0
"""Wall-clock seconds without `measured_js` after which the arm is gone: the watch ends."""
NO_ARM = 120.0
"""Wall-clock seconds a watch waits for the arm's first `measured_js` before it ends."""
IMAGE_TIMEOUT = 0.5
"""Seconds without a new pair of images before the watchdog stops the arm."""


@dataclass
class WatchState:
    """Where the watch is: frames seen, the last images' stamp, the previous frame's tokens and
    their encoding time, the engaged motion, and the arm-clock times (s) of events."""

    frames: int = 0
    image_stamp: float = -math.inf
    last_image: float = 0.0
    previous: tuple | None = None
    motion: GuardedIntervention | None = None
    sample: JointSample | None = None
    """The motion's latest state, streamed at every tick."""
    sample_time: float = 0.0
    """When `sample` is meant for (s of the arm's clock): the motion steps once a tick (ticks
    come once a period), more where the arm's clock ran on by more than a period since."""
    streamed: bool = False
    """Whether the motion's first state (the arm's setpoint) was sent."""
    rested: bool = False
    """Whether `sample` is the motion's last (at rest)."""
    held: bool = False
    """Whether the watch sent `hold` on a fault."""
    final: float | None = None
    delivered: float | None = None
    ended: str | None = None
    frozen: FrozenViews = field(default_factory=FrozenViews)
    limits: dict[str, float] = field(default_factory=dict)
    progress: float | None = None
    latency: float | None = None


class Watcher:
    """Watches the arm under `config.namespace` on `transport` with the loaded `parts`."""

    def __init__(self, config: WatchConfig, parts: RunParts, transport: Transport) -> None:
        self.config, self.parts, self.transport = config, parts, transport
        self.shown = (*CAMERA_NAMES, JOINT_VIEW) if parts.monitor.normalisations else CAMERA_NAMES
        settings = MotionSettings(config.retract_distance)
        self.supervision = Supervision(
            config.intervene, config.latency_budget, PSM_LIMITS, settings
        )
        self.supervisor = self.supervision.supervisor
        self.record = RunRecord(log=MotionLog(rate=1.0 / STATE_PERIOD))
        self.state = WatchState()
        self.run = config.run_config()
        self.lock = threading.Lock()
        """Held by a tick and by `check_alive` (another thread's transport calls the ticks)."""
        self.began = time.monotonic()
        self.start: float | None = None
        self.stamp = self.now = 0.0
        """The last tick's stamp, and the arm's clock then from its first message (s)."""
        self.images: dict[str, Image] = {}
        for view, name in (("fixed", config.fixed_topic), ("wrist", config.wrist_topic)):
            transport.subscribe(name, Image, self._keep_image(view))
        parts.monitor.reset()
        transport.advertise(SUPERVISOR.under(config.namespace), String)
        transport.advertise(STEP.under(config.namespace), Empty)
        # in lockstep the twin waits while this watch computes: wall-clock age says nothing
        timeout = config.state_timeout if config.clock == "real" else math.inf
        # last: over ROS 2 its ticks may begin at once, on the executor's thread
        self.arm = CrtkArm(transport, config.namespace, timeout, on_message=self._on_message)

    def _keep_image(self, view: str):  # type: ignore[no-untyped-def]
        def keep(message: Message) -> None:
            self.images[view] = message  # type: ignore[assignment]
            self._on_message(view, message)

        return keep

    @property
    def done(self) -> bool:
        return self.state.ended is not None

    def _on_message(self, name: str, message: Message) -> None:
        """Tick once per state period: with clock `real` on every `measured_js`; in lockstep
        once every topic a tick reads holds that period's message (over ROS 2 they come in any
        order), then ask the twin for the next period."""
        if name not in READS and name not in CAMERA_NAMES:
            return
        with self.lock:
            stamp = self._period(name, message)
            if stamp is not None and not self.done:
                if self.start is None:
                    self.start = stamp
                self.stamp, now = stamp, stamp - self.start
                self.now = now
                try:
                    self._tick(now)
                except StaleState as error:
                    self._fault(now, f"{WATCHDOG}arm state stale: {error}")
                mode = String(self.supervisor.mode.value)
                self.transport.publish(SUPERVISOR.under(self.config.namespace), mode)
        again = name == "measured_js" and (self.done or self._seen_again())
        if self.config.clock == "lockstep" and (stamp is not None or again):
            self.transport.publish(STEP.under(self.config.namespace), Empty())

    def _images_of(self, stamp: float) -> bool:
        """Lockstep: whether both views hold the images of the control step `stamp` lies in
        (the twin sends them before the step's physics; at a step's first instant, the
        previous step's)."""
        physics = round(stamp * PHYSICS_HZ)
        start = (physics - 1) // SUBSTEPS * SUBSTEPS / PHYSICS_HZ if physics > 0 else 0.0
        return all(
            view in self.images and self.images[view].header.stamp >= start - 1e-9
            for view in CAMERA_NAMES
        )

    def _seen_again(self) -> bool:
        """Whether the twin sent the period it ticked on again (it waits for a step: the last
        one may not have reached it)."""
        return self.start is not None and self._connected() and self._stamps() == {self.stamp}

    def _stamps(self) -> set[float]:
        """The stamps of the latest message of every topic a tick reads."""
        latest = self.arm.topics.latest
        return {latest[n][0].header.stamp for n in READS}  # type: ignore[union-attr]

    def _period(self, name: str, message: Message) -> float | None:
        """The stamp of a new state period to tick on, or None."""
        if not self._connected():
            return None
        if self.config.clock == "real":
            stamp = message.header.stamp  # type: ignore[union-attr]
            if name != "measured_js":
                return None
        else:
            stamps = self._stamps()
            if len(stamps) != 1 or not self._images_of(next(iter(stamps))):
                return None
            (stamp,) = stamps
        new = self.start is None or stamp - self.start > self.now + 1e-9
        return stamp if new else None

    def _connected(self) -> bool:
        """Whether every state topic a tick reads has come once (over ROS 2 each is discovered
        on its own): the watch starts then, and only then can the arm's state be stale."""
        return all(name in self.arm.topics.latest for name in READS)

    def _tick(self, now: float) -> None:
        arm, state = self.arm, self.state
        setpoint = arm.setpoint_js()
        action = np.append(setpoint.position, arm.jaw.setpoint_js().position[:1])
        self.record.log.record(arm)
        if self.supervisor.policy_in_control:  # the dVRK PID's own check, every state period
            reason = TRACKING.check(setpoint.position, arm.measured_js().position)
            if reason is not None:
                self._alarm(now, reason)
        self._frame(now, action)
        if self.supervisor.policy_in_control and now - state.last_image > IMAGE_TIMEOUT:
            self._alarm(now, f"{WATCHDOG}no camera images for {IMAGE_TIMEOUT * 1e3:.0f} ms")
        self._deliver(now)
        self._control(now, setpoint)
        self._end(now)

    def _alarm(self, now: float, reason: str) -> None:
        """The watchdog's alarm of `reason`, acting now."""
        self.supervision.alarm(self.state.frames, now, reason)
        self._deliver(now)

    def _deliver(self, now: float) -> None:
        """Deliver the first queued verdict due by now (`Supervision.deliver`)."""
        if self.supervision.deliver(now) is None:
            return
        self.state.delivered = now if self.state.delivered is None else self.state.delivered
        self.record.heard(len(self.record.log) - 1, self.supervisor.mode)

    def _fault(self, now: float, reason: str) -> None:
        """The arm's state is stale: alarm and `hold` at once (a motion engaged later starts
        from rest)."""
        self._alarm(now, reason)
        self.arm.hold()
        self.state.held = True

    def _frame(self, now: float, action: np.ndarray) -> None:
        """Score the previous frame with `action` (its goal, reached now) once both views have
        a newer image; annotate the frame for the video."""
        state, config = self.state, self.config
        fixed, wrist = self.images.get("fixed"), self.images.get("wrist")
        if fixed is None or wrist is None:
            return
        stamp = min(fixed.header.stamp, wrist.header.stamp)
        if stamp <= state.image_stamp:
            return
        state.image_stamp, state.last_image = stamp, now
        try:
            observation = {OBS_IMAGE_FIXED: _view(fixed), OBS_IMAGE_WRIST: _view(wrist)}
        except ValueError as error:  # the monitor cannot watch: the intervention stops the arm
            self._alarm(now, f"{WATCHDOG}{error}")
            return
        score: dict[str, float | None] = dict.fromkeys(self.shown)
        state.latency = None
        if self.supervisor.policy_in_control:
            joints = self.arm.measured_js().position
            if (frozen := state.frozen.update(list(observation.values()), joints)) is not None:
                self._alarm(now, frozen)
            begin = time.perf_counter()
            tokens = self.parts.encoder.encode_views(list(observation.values()))
            encode = time.perf_counter() - begin
            if state.previous is not None:
                seen = stamp - (self.start or 0.0)  # the frame's time on the arm's clock
                score = self._score(now, seen, action, *state.previous)
            state.previous = (tokens, encode)
        if state.frames > 0:  # the verdict on the previous frame's step, or none (intervening)
            self._row(now, score)
        self.record.frames.append(
            annotate(
                observation,
                config.scorer,
                score,
                state.limits,
                self.supervisor,
                self.shown,
                state.delivered,
            )
        )
        state.frames += 1

    def _row(self, now: float, score: dict[str, float | None]) -> None:
        """`scores.csv`'s row of the step before this frame's, as `twin run` writes it."""
        state, config = self.state, self.config
        self.record.add_row(
            state.frames - 1,
            self.supervisor.mode,
            config.scorer,
            score,
            state.limits,
            self.shown,
            state.progress,
            state.latency,
            arm_time=now,
        )

    def _score(self, now: float, seen: float, action: np.ndarray, tokens, encode: float):  # type: ignore[no-untyped-def]
        """The verdict on the previous frame (step `frames - 1`) with its action, now that the
        frame `seen` (s) came; queue an alarm for its delivery (measured: now; else the latency
        after `seen`)."""
        state, config = self.state, self.config
        scored = score_step(self.parts, self.run, self.shown, tokens, action)
        assert scored.compute is not None  # the monitor computed it here
        compute = scored.compute + encode
        self.record.compute.append(compute)
        measured = config.latency == "measured"
        state.latency = compute if measured else float(config.latency)
        state.limits, state.progress = scored.limits, scored.progress
        ready = now if measured else None
        self.supervision.verdict(state.frames - 1, seen, state.latency, scored.reason, ready)
        return scored.score

    def _control(self, now: float, setpoint: JointState) -> None:
        """Once engaged: the intervention's next setpoint (or `hold`); its final state once the
        motion is over and the arm settled (`intervene.motion.settled`)."""
        state, supervisor = self.state, self.supervisor
        if supervisor.mode is not Mode.INTERVENING:
            return
        if state.motion is None:
            state.motion = self.supervision.engage(STATE_PERIOD)
            zero = np.zeros_like(setpoint.velocity)
            velocity = zero if state.held else setpoint.velocity  # held: at rest, whatever came
            state.sample = JointSample(setpoint.position, velocity, zero)
            state.sample_time = now
        if isinstance(state.motion.controller, Hold):
            if self.supervision.motion_ended is None:
                self.arm.hold()  # the dVRK's own: keep the setpoint at once
            done = True
        else:  # stream the motion's latest state by the arm's clock, with the time it is for
            assert state.sample is not None
            steps = max(1, math.floor((now - state.sample_time) / STATE_PERIOD))
            for _ in range(steps if state.streamed else 0):  # a late tick catches up
                if not state.rested:
                    state.sample, state.rested = state.motion.step(state.sample)
                    state.sample_time += STATE_PERIOD
            state.streamed = True
            stamp = (self.start or 0.0) + state.sample_time
            self.arm.servo_jp(state.sample.position, state.sample.velocity, stamp)
            done = state.rested
        if done and self.supervision.settle(self.record.log, state.frames, now):
            self.arm.hold()
            self.record.settled = len(self.record.log)
            state.final = now

    def _end(self, now: float) -> None:
        operating = self.arm.topics.latest.get("operating_state")
        if operating is not None and operating[0].state == "DISABLED" and now > 0:  # type: ignore[union-attr]
            self.state.ended = "the arm was disabled"
        elif self.state.final is not None and now - self.state.final >= AFTER:
            self.state.ended = f"{AFTER:.0f} s after the final state"
        elif self.config.duration is not None and now >= self.config.duration:
            self.state.ended = f"after {self.config.duration:g} s"

    def silent(self, timeout: float) -> bool:
        """Whether no `measured_js` came for `timeout` s (wall clock) since the first."""
        entry = self.arm.topics.latest.get("measured_js")
        return entry is not None and time.monotonic() - entry[1] > timeout

    def unheard(self) -> bool:
        """Whether no `measured_js` has come at all."""
        return self.arm.topics.latest.get("measured_js") is None

    def gone(self) -> bool:
        """Whether the arm went silent (`SILENT`) or was never heard."""
        return self.silent(SILENT) or self.unheard()

    def check_alive(self, timeout: float) -> None:
        """For a transport that delivers from another thread: end the watch once the arm is
        disabled or gone (`SILENT`) or was never heard (`NO_ARM`), and with clock `real` stop
        the arm if no state came for `timeout` s, since the tick that would notice never runs
        (in lockstep the twin waits for this watch: a pause in its messages is the watch's
        own)."""
        with self.lock:
            self._end(self.now)
            if self.done:
                return
            if self.silent(SILENT):
                self.state.ended = "the arm went silent"
            elif self.unheard() and time.monotonic() - self.began > NO_ARM:
                self.state.ended = (
                    f"no {self.config.namespace} measured_js in {NO_ARM:g} s: is the arm (a dVRK "
                    "or twin serve) publishing on this transport?"
                )
            elif self.config.clock == "real" and self.start is not None and self.silent(timeout):
                reason = f"{WATCHDOG}no measured_js for {timeout * 1e3:.0f} ms"
                if self.supervisor.hears(reason):
                    self._fault(self.now, reason)


def _view(image: Image) -> np.ndarray:
    """The image as the monitor takes it, `(224, 224, 3)` uint8; ValueError otherwise."""
    array = image.array()
    if array.shape != (IMAGE_SIZE, IMAGE_SIZE, 3):
        raise ValueError(
            f"camera image {image.height}x{image.width}: the monitor takes {IMAGE_SIZE}x"
            f"{IMAGE_SIZE} rgb8 (resize it upstream)"
        )
    return array
