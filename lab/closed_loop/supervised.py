"""`twin run`'s episode: the driver (policy or expert) under a supervisor, the monitor scoring every
step, and on an alarm the registered intervention (`intervene.interventions`) and, for a hand-off,
the operator (`intervene.handoff`). It is `lab.episode.rollout` with a `SupervisedDriver`.

The supervision core (`intervene.supervision`) runs on simulated time, counted in physics
steps: the monitor's verdict on step t is delivered after its compute latency
(`RunConfig.latency`) at the physics step it lands on, the policy drives until then, and the
intervention takes over from that step, from the interpolator's position and velocity. A verdict
later than `RunConfig.latency_budget` is the watchdog's alarm at the budget's end, as are frozen
cameras and a joint measured beyond the dVRK's tracking tolerance off its setpoint. The
intervention's final state (paused, retracted, handed off) is entered once its motion is over and
the arm is at rest. Every physics step is logged (`intervene.motion`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from intervene.arm import Arm
from intervene.controllers import JointSample
from intervene.guard import GuardedIntervention
from intervene.handoff import Operator, make_operator
from intervene.interventions import MotionSettings
from intervene.supervision import Supervision
from intervene.supervisor import WATCHDOG, FrozenViews, Mode
from lab import operators  # noqa: F401  (registers the scripted-expert operator)
from lab.closed_loop.folder import annotate, write_run
from lab.closed_loop.record import PSM_LIMITS, RunRecord, metrics_of
from lab.defaults import HANDOFF_EXTRA_STEPS
from lab.episode import Driver, Frame, Handover, Tick, rollout, tracking_alarm
from monitor.calibration import JOINT_VIEW
from monitor.online import MonitorStep
from scenarios import Scenario
from twin.constants import (
    CAMERA_NAMES,
    CONTROL_PERIOD,
    OBS_IMAGE_FIXED,
    OBS_IMAGE_WRIST,
    OBS_STATE,
    PHYSICS_HZ,
    SUBSTEPS,
)

if TYPE_CHECKING:
    from lab.closed_loop.config import RunConfig, RunParts


class InterventionTick:
    """A `Tick`: the intervention commands the arm before every physics step (the jaw keeps its
    setpoint), starting from the setpoint's position and velocity (the interpolator's, at rest
    in acceleration), its every setpoint checked by the guard (`intervene.guard`); `done` once
    its motion is over."""

    def __init__(self, psm: Arm, intervention: GuardedIntervention) -> None:
        self.psm, self.intervention = psm, intervention
        self.sample: JointSample | None = None
        self.done = False

    def __call__(self) -> None:
        if self.sample is None:
            setpoint = self.psm.setpoint_js()
            self.sample = JointSample(
                setpoint.position, setpoint.velocity, np.zeros_like(setpoint.velocity)
            )
        self.sample, self.done = self.intervention.step(self.sample)
        self.psm.servo_jp(self.sample.position, self.sample.velocity)


def _hold() -> None:
    """The arm keeps its setpoint."""


def physics_steps(seconds: float) -> int:
    """Physics steps until `seconds` have passed (a delay lands on the next physics step)."""
    return math.ceil(seconds * PHYSICS_HZ - 1e-9)


class SupervisedDriver(Driver):
    """Drives with the parts' driver while the supervisor lets it, the monitor scoring every
    step; the intervention, the hold and the operator after an alarm is delivered."""

    def __init__(self, config: RunConfig, parts: RunParts) -> None:
        self.config, self.parts = config, parts
        joint = bool(parts.monitor.normalisations)
        self.shown = (*CAMERA_NAMES, JOINT_VIEW) if joint else CAMERA_NAMES
        self.keep_frames = True
        """Whether the annotated frames are kept for the video (the observations have images)."""

    def reset(self, scenario: Scenario) -> None:
        assert scenario.world is not None
        self.psm = scenario.world.psm
        self.parts.driver.reset(scenario)
        self.parts.monitor.reset()
        config = self.config
        settings = MotionSettings(config.retract_distance)
        self.supervision = Supervision(
            config.intervene, config.latency_budget, PSM_LIMITS, settings
        )
        self.supervisor = self.supervision.supervisor
        self.record = RunRecord()
        scenario.world.substep_hooks.append(lambda _step: self.record.log.record(self.psm))
        self.frozen = FrozenViews()
        self.intervention: InterventionTick | None = None
        self.operator: Operator | None = None
        self.operator_fault: str | None = None
        self.fallback: InterventionTick | None = None
        """The pause that took over from a failing operator."""
        self.steps = scenario.task.max_steps
        self.action = self._setpoint()
        self.score: dict[str, float | None] | None = None
        self.tracking: float | None = None
        """This step's tracking score, with the tracking channel on."""
        self.limits: dict[str, float] = {}
        """This step's thresholds per view, in the scores' units (they follow progress)."""
        self.progress: float | None = None
        self.latency: float | None = None

    def limit(self, scenario: Scenario) -> int:
        return self.steps

    def command(self, scenario: Scenario, frame: Frame) -> np.ndarray | Tick | Handover:
        supervisor, start = self.supervisor, frame.step * SUBSTEPS
        self.score, self.latency, self.ticked, self.tracking = None, None, False, None
        if supervisor.policy_in_control:
            sent = self.action  # the target of the step before, this step's tracking is of
            act = partial(self.parts.driver.command, scenario, frame)
            proposed = supervisor.watch(frame.step, "policy", act)
            if proposed is None:  # the policy failed: the watchdog's alarm acts at once
                self.record.heard(start, supervisor.mode)
            self.action = proposed if proposed is not None else self.action
            self.score = self._monitor_step(frame)
            self._check_views(frame)
            self._check_tracking(scenario, frame, sent)
            at = self._deliver(frame.step, start)
            if supervisor.policy_in_control:
                return self.action
            if at is not None and at > 0:
                return Handover(self.action, self._takeover(), at)
        if supervisor.mode is Mode.HANDED_OFF:
            return self._operate(scenario, frame)
        if supervisor.mode is Mode.INTERVENING:
            self.ticked = True
            return self._takeover()
        return _hold  # PAUSED or RETRACTED

    def _operate(self, scenario: Scenario, frame: Frame) -> np.ndarray | Tick:
        """The operator's next joint target; an operator that raises or returns anything but 7
        finite values is a fault: from then on the arm pauses from its setpoint."""
        if self.operator_fault is None:
            try:
                if self.operator is None:
                    self.steps = scenario.task.max_steps + HANDOFF_EXTRA_STEPS
                    self.operator = make_operator(self.config.operator, scenario=scenario)
                    self.operator.take_over()
                action = np.asarray(self.operator.act(frame.observation), dtype=float)
                problem = None
                if action.shape != (7,) or not np.all(np.isfinite(action)):
                    problem = f"returned {action.tolist()}, not 7 finite values"
            except Exception as error:  # noqa: BLE001  (a failing operator must not keep the arm)
                problem = f"raised {type(error).__name__}: {error}"
            if problem is None:
                self.action = action
                return action
            self.operator_fault = f"operator {self.config.operator} {problem}: paused"
            self.fallback = InterventionTick(self.psm, self.supervision.fallback(1.0 / PHYSICS_HZ))
        assert self.fallback is not None
        return self.fallback

    @property
    def fault(self) -> str | None:
        """Why the guard stopped the intervention's controller or the operator (the arm then
        paused), or None."""
        guard = None if self.intervention is None else self.intervention.intervention.fault
        return guard or self.operator_fault

    def _check_views(self, frame: Frame) -> None:
        """The watchdog's frozen-camera check (`FrozenViews`): its alarm acts at once."""
        observation = frame.observation
        views = [observation[OBS_IMAGE_FIXED], observation[OBS_IMAGE_WRIST]]
        reason = self.frozen.update(views, observation[OBS_STATE][:6])
        if reason is not None:
            self.supervision.alarm(frame.step, frame.step * CONTROL_PERIOD, reason)

    def _check_tracking(self, scenario: Scenario, frame: Frame, sent: np.ndarray) -> None:
        """The watchdog's tracking check (`lab.episode.tracking_alarm`), then, with the tracking
        channel on, the arm's joints measured against the target `sent` the step before
        (`monitor.tracking.TrackingChannel`): either alarm acts at once."""
        reason = tracking_alarm(scenario, frame)
        channel = self.parts.tracking
        if channel is not None and frame.step > 0:
            self.tracking = channel.step_score(sent, frame.observation[OBS_STATE])
            reason = reason or channel.alarm(self.tracking)
        if reason is not None:
            self.supervision.alarm(frame.step, frame.step * CONTROL_PERIOD, reason)

    def _takeover(self) -> InterventionTick:
        if self.intervention is None:  # the run's, or the watchdog's fallback under none
            motion = self.supervision.engage(1.0 / PHYSICS_HZ)
            self.intervention = InterventionTick(self.psm, motion)
        self.ticked = True
        return self.intervention

    def _settle(self, step: int) -> None:
        """The intervention's motion is over: enter its final state once it has settled."""
        if self.supervision.settle(self.record.log, step, step * CONTROL_PERIOD):
            self.record.settled = len(self.record.log)
            self.psm.hold()

    def _deliver(self, step: int, start: int) -> int | None:
        """Deliver the first queued verdict that lands in this period (physics steps `start` to
        `start + SUBSTEPS`): the supervisor hears the alarm; returns the physics step of the
        period it landed at, or None."""
        verdict = self.supervision.deliver((start + SUBSTEPS - 1) / PHYSICS_HZ)
        if verdict is None:
            return None
        at = max(physics_steps(verdict.due), start)
        self.record.heard(at, self.supervisor.mode)
        return at - start

    def after(self, scenario: Scenario, frame: Frame) -> None:
        if self.ticked:
            assert self.intervention is not None
            self.action = self._setpoint()
            if self.intervention.done:
                self._settle(scenario.steps)
        if self.score is None:  # the monitor keeps watching while an intervention drives
            self.score = self._monitor_step(frame)
        score, channel = self.score, self.parts.tracking
        self.record.add_row(
            frame.step,
            self.supervisor.mode,
            self.config.scorer,
            score,
            self.limits,
            self.shown,
            self.progress,
            self.latency,
            tracking=None if channel is None else (self.tracking, channel.threshold),
        )
        if not self.keep_frames:
            return
        self.record.frames.append(
            annotate(
                frame.observation,
                self.config.scorer,
                score,
                self.limits,
                self.supervisor,
                self.shown,
                None if self.record.delivery is None else self.record.delivery / PHYSICS_HZ,
            )
        )

    def _setpoint(self) -> np.ndarray:
        return np.append(self.psm.setpoint_js().position, self.psm.jaw.setpoint_js().position)

    def _score(self, frame: Frame) -> Scored | None:
        """This step's verdict: the monitor on the step's tokens with `self.action` (a branch
        gives the stored rollout's instead, `lab.closed_loop.branch`)."""
        assert frame.tokens is not None
        return score_step(self.parts, self.config, self.shown, frame.tokens, self.action)

    def _monitor_step(self, frame: Frame) -> dict[str, float | None]:
        """Score this step (`_score`); queue an alarm (the monitor's above the threshold, or the
        watchdog's on a failure or a late verdict) for its delivery."""
        config = self.config
        scored = self._score(frame)
        if scored is None:  # nothing scores this step (a branch after its take-over)
            self.limits, self.progress, self.latency = {}, None, None
            return dict.fromkeys(self.shown)
        compute = None
        if scored.compute is not None:
            compute = scored.compute + frame.seconds.get("encode", 0.0)
            self.record.compute.append(compute)
        measured = config.latency == "measured"
        self.latency = compute if measured and compute is not None else float(config.latency)
        seen = frame.step * CONTROL_PERIOD  # the verdict lands in simulated time, measured or not
        self.supervision.verdict(frame.step, seen, self.latency, scored.reason)
        self.limits, self.progress = scored.limits, scored.progress
        return scored.score


@dataclass(frozen=True)
class Scored:
    """One step's verdict: the score per shown view (None before the monitor has its history),
    the thresholds in the scores' units, the progress, the compute time (s, latents and score;
    None where nothing was computed: a branch's stored scores), and the alarm's reason (the
    monitor's above its threshold, or the watchdog's when it raised or returned a non-finite
    score) or None."""

    score: dict[str, float | None]
    limits: dict[str, float]
    progress: float | None
    compute: float | None
    reason: str | None


def score_step(parts: RunParts, config, shown, tokens, action: np.ndarray) -> Scored:  # type: ignore[no-untyped-def]
    """Latents of both views' `tokens` `(2, 16, 16, C)`, the monitor's update with the step's
    7-D `action`, and the verdict of `config.scorer` on `config.view` (`twin run`, `twin
    watch`)."""
    monitor = parts.monitor
    begin = time.perf_counter()
    latents = {
        v: monitor.models.latents(v, tokens[i : i + 1])[0] for i, v in enumerate(CAMERA_NAMES)
    }
    try:
        result = monitor.update(latents, action)
    except Exception as error:  # noqa: BLE001  (any failure of the monitor stops the arm)
        failed = f"{WATCHDOG}monitor raised {type(error).__name__}: {error}"
        return Scored(dict.fromkeys(shown), {}, None, time.perf_counter() - begin, failed)
    return verdict_of(result, config, shown, time.perf_counter() - begin)


def verdict_of(result: MonitorStep, config, shown, compute: float | None) -> Scored:  # type: ignore[no-untyped-def]
    """The verdict of `config.scorer` on `config.view` in the monitor's `result`: the
    watchdog's when any score is non-finite, else the monitor's alarm (`MonitorStep.alarms`)."""
    values = [v for by_view in result.scores.values() for v in by_view.values()]
    if any(v is not None and not math.isfinite(v) for v in values):
        failed = f"{WATCHDOG}monitor returned a non-finite value"
        return Scored(dict.fromkeys(shown), {}, None, compute, failed)
    score, limits = result.scores[config.scorer], result.limits[config.scorer]
    value, limit = score[config.view], limits[config.view]
    above = result.alarms[config.scorer][config.view]
    reason = f"{config.scorer} {config.view} score {value:.3g} > {limit:.3g}" if above else None
    return Scored(score, limits, result.progress, compute, reason)


def run_episode(config: RunConfig, parts: RunParts, out: Path) -> dict:
    """Run one supervised episode (on one torch thread, as every rollout), write the run folder
    (`lab.closed_loop.record`), return the metrics."""
    limits = parts.thresholds.get(config.scorer, {})
    if config.view not in limits:
        raise ValueError(f"no {config.scorer} threshold for the view {config.view!r}: recalibrate")
    scenario = Scenario(config.scenario)
    driver = SupervisedDriver(config, parts)
    try:
        outcome = rollout(scenario, config.seed, driver, encoder=parts.encoder)
        metrics = metrics_of(
            config, parts, scenario, driver.supervisor, driver.record, driver.fault, outcome.flags
        )
        write_run(out, config, parts, metrics, driver.record, limits, driver.shown)
    finally:
        scenario.close()
    return metrics
