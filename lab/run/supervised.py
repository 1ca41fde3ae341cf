"""`twin run`'s episode: the driver (policy or expert) under a supervisor, the monitor scoring every
step, and on an alarm the registered intervention (`intervene.interventions`) and, for a hand-off,
the operator (`intervene.handoff`). It is `lab.episode.rollout` with a `SupervisedDriver`."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from intervene.controllers import Intervention, JointLimits, JointSample
from intervene.handoff import Operator, make_operator
from intervene.interventions import MotionSettings, intervention_kind
from intervene.supervisor import Mode, Supervisor
from lab import operators  # noqa: F401  (registers the scripted-expert operator)
from lab.defaults import HANDOFF_EXTRA_STEPS
from lab.episode import Driver, Frame, Tick, rollout
from lab.run.record import annotate, metrics_of, write_run
from monitor.calibration import JOINT_VIEW
from scenarios import Scenario
from twin.constants import (
    ACCELERATION_LIMITS,
    CAMERA_NAMES,
    JERK_LIMITS,
    JOINT_LOWER,
    JOINT_UPPER,
    PHYSICS_HZ,
    VELOCITY_LIMITS,
)

if TYPE_CHECKING:
    from lab.run.config import RunConfig, RunParts

PSM_LIMITS = JointLimits(
    JOINT_LOWER, JOINT_UPPER, VELOCITY_LIMITS, ACCELERATION_LIMITS, JERK_LIMITS
)


class InterventionTick:
    """A `Tick`: the intervention commands the arm at every physics step (the jaw keeps its
    setpoint), each setpoint appended to `setpoints`; `done` once its motion is over."""

    def __init__(self, psm, intervention: Intervention, setpoints: list[JointSample]) -> None:  # type: ignore[no-untyped-def]
        self.psm, self.intervention, self.setpoints = psm, intervention, setpoints
        self.done = False

    def __call__(self) -> None:
        js = self.psm.measured_js()
        previous = self.setpoints[-1].acceleration if self.setpoints else np.zeros(6)
        state = JointSample(js.position, js.velocity, previous)
        sample, self.done = self.intervention.step(state)
        self.setpoints.append(sample)
        self.psm.servo_jp(sample.position, sample.velocity)


def _hold() -> None:
    """The arm keeps its setpoint."""


@dataclass
class RunRecord:
    """What a run keeps of every step: `rows` (step, mode, scores) for `scores.csv`, the
    annotated `frames` for the video, the monitor's latencies (s), the tool tip's path and the
    intervention's setpoints at 240 Hz, and the step at which its motion was over."""

    rows: list[dict] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)
    latencies: list[float] = field(default_factory=list)
    tip_path: list[np.ndarray] = field(default_factory=list)
    setpoints: list[JointSample] = field(default_factory=list)
    rest_step: int | None = None


class SupervisedDriver(Driver):
    """Drives with `inner` while the supervisor lets it, the monitor scoring every step; the
    intervention, the hold and the operator after an alarm."""

    def __init__(self, config: RunConfig, parts: RunParts, view_limits: dict[str, float]) -> None:
        self.config, self.parts, self.view_limits = config, parts, view_limits
        self.shown = (*CAMERA_NAMES, JOINT_VIEW) if parts.monitor.scales else CAMERA_NAMES

    def reset(self, scenario: Scenario) -> None:
        assert scenario.world is not None
        self.psm = scenario.world.psm
        self.parts.driver.reset(scenario)
        self.parts.monitor.reset()
        budget = self.config.latency_budget
        self.supervisor = Supervisor(
            self.config.intervene, latency_budget=float("inf") if budget is None else budget
        )
        self.record = RunRecord()
        self.intervention: InterventionTick | None = None
        self.operator: Operator | None = None
        self.steps = scenario.task.max_steps
        self.action = self._setpoint()
        self.score: dict[str, float | None] | None = None

    def limit(self, scenario: Scenario) -> int:
        return self.steps

    def command(self, scenario: Scenario, frame: Frame) -> np.ndarray | Tick:
        supervisor = self.supervisor
        self.score, self.ticked = None, False
        if supervisor.policy_in_control:
            act = partial(self.parts.driver.command, scenario, frame)
            proposed = supervisor.watch(frame.step, "policy", act)
            self.action = proposed if proposed is not None else self.action
            self.score = self._monitor_step(frame)
        self.record.tip_path.append(self.psm.measured_cp()[:3, 3].copy())
        if supervisor.policy_in_control:
            return self.action
        if supervisor.mode is Mode.HANDED_OFF:
            if self.operator is None:
                self.operator = make_operator(self.config.operator, scenario=scenario)
                self.operator.take_over()
                self.steps = scenario.task.max_steps + HANDOFF_EXTRA_STEPS
            self.action = self.operator.act(frame.observation)
            return self.action
        if supervisor.mode is Mode.INTERVENING:
            if self.intervention is None:
                kind = intervention_kind(self.config.intervene)
                assert kind.motion is not None, f"{kind.name} has no motion"
                settings = MotionSettings(self.config.retract_distance)
                motion = kind.motion(PSM_LIMITS, 1.0 / PHYSICS_HZ, settings)
                self.intervention = InterventionTick(self.psm, motion, self.record.setpoints)
            self.ticked = True
            return self.intervention
        return _hold  # PAUSED or RETRACTED

    def after(self, scenario: Scenario, frame: Frame) -> None:
        if self.ticked:
            assert self.intervention is not None
            self.action = self._setpoint()
            if self.intervention.done:
                self.record.rest_step = scenario.steps
                self.supervisor.finished(scenario.steps)
                self.psm.hold()
        if self.score is None:  # the monitor keeps watching while an intervention drives
            self.score = self._monitor_step(frame)
        score = self.score
        self.record.rows.append(
            {
                "step": frame.step,
                "mode": self.supervisor.mode.value,
                **{f"{self.config.scorer}_{v}": score[v] for v in self.shown},
            }
        )
        self.record.frames.append(
            annotate(
                frame.observation,
                self.config.scorer,
                score,
                self.view_limits,
                self.supervisor,
                self.shown,
            )
        )

    def _setpoint(self) -> np.ndarray:
        return np.append(self.psm.setpoint_js().position, self.psm.jaw.setpoint_js().position)

    def _monitor_step(self, frame: Frame) -> dict[str, float | None]:
        """Score this step's latents with `self.action`; report an alarm to the supervisor."""
        monitor, config, limits = self.parts.monitor, self.config, self.view_limits
        start = time.perf_counter()
        tokens = frame.tokens
        assert tokens is not None
        latents = {
            v: monitor.models.latents(v, tokens[i : i + 1])[0] for i, v in enumerate(CAMERA_NAMES)
        }
        result = self.supervisor.watch(
            frame.step, "monitor", partial(monitor.update, latents, self.action)
        )
        self.record.latencies.append(time.perf_counter() - start)
        if result is None:
            return dict.fromkeys(self.shown)
        score = result.scores[config.scorer]
        value, limit = score[config.view], limits[config.view]
        if value is not None and value > limit:
            self.supervisor.report(
                frame.step, True, f"{config.scorer} {config.view} score {value:.3g} > {limit:.3g}"
            )
        return score


def run_episode(config: RunConfig, parts: RunParts, out: Path) -> dict:
    """Run one supervised episode (on one torch thread, as every rollout), write the run folder
    (`lab.run.record`), return the metrics."""
    limits = parts.thresholds.get(config.scorer, {})
    if config.view not in limits:
        raise ValueError(f"no {config.scorer} threshold for the view {config.view!r}: recalibrate")
    scenario = Scenario(config.scenario)
    driver = SupervisedDriver(config, parts, limits)
    try:
        outcome = rollout(scenario, config.seed, driver, encoder=parts.encoder)
        metrics = metrics_of(config, parts, scenario, driver, outcome.flags)
        write_run(out, config, parts, metrics, driver.record, limits, driver.shown)
    finally:
        scenario.close()
    return metrics
