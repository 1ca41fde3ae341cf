"""What a run keeps as it goes (`RunRecord`: the rows of `scores.csv`, the frames, the motion),
its `metrics.json` and the summary printed for a person; `lab.closed_loop.folder` writes the
run folder.

Times are simulated seconds from the episode's start; the alarm acts when it is delivered (its
scored step plus the monitor's latency), and the stop is measured at physics resolution
(`intervene.motion`) from the delivery to rest.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from intervene.controllers import JointLimits
from intervene.interventions import InterventionKind
from intervene.motion import MotionLog, stop_metrics
from intervene.supervisor import Mode, Supervisor
from scenarios import Scenario
from twin.constants import (
    ACCELERATION_LIMITS,
    CONTROL_PERIOD,
    JERK_LIMITS,
    JOINT_LOWER,
    JOINT_UPPER,
    PHYSICS_HZ,
    VELOCITY_LIMITS,
)

if TYPE_CHECKING:
    from lab.closed_loop.config import RunConfig, RunParts

PSM_LIMITS = JointLimits(
    JOINT_LOWER, JOINT_UPPER, VELOCITY_LIMITS, ACCELERATION_LIMITS, JERK_LIMITS
)
"""The PSM's joint limits, which every intervention keeps and every stop is measured against."""

MOTOR_NOTE = (
    "hold keeps the last setpoint at once: the stop is the twin's position motor braking (gain "
    "0.6 per physics step, capped at the velocity limits), not the dVRK's PID"
)


TRACKING = "tracking"
"""What `scores.csv` names the arm's tracking channel (`monitor.tracking`) among the views."""
TRACKING_SCORE = "tracking_score"
TRACKING_LIMIT = f"threshold_{TRACKING}"


def score_column(scorer: str, view: str) -> str:
    """The `scores.csv` column of a view's score by `scorer`, or of the tracking channel's."""
    return TRACKING_SCORE if view == TRACKING else f"{scorer}_{view}"


@dataclass
class RunRecord:
    """What a run keeps: `rows` (step, mode, scores, latency) for `scores.csv`, the annotated
    `frames` for the video, every physics step's motion (`log`), the physics step at which the
    alarm was delivered and the one the intervention took the arm at, and the monitor's compute
    times (s)."""

    rows: list[dict] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list)
    log: MotionLog = field(default_factory=lambda: MotionLog(PHYSICS_HZ))
    delivery: int | None = None
    takeover: int | None = None
    """The alarm's delivery, or later: a watchdog's fault after the monitor's alarm under `none`."""
    settled: int | None = None
    """The physics step the intervention's final state was entered (its motion over, the arm at
    rest or waited for)."""
    compute: list[float] = field(default_factory=list)

    def add_row(
        self,
        step: int,
        mode: Mode,
        scorer: str,
        score: dict[str, float | None],
        limits: dict[str, float],
        shown: tuple[str, ...],
        progress: float | None,
        latency: float | None,
        arm_time: float | None = None,
        tracking: tuple[float | None, float] | None = None,
    ) -> None:
        """`scores.csv`'s row of control step `step`: its time on the arm's clock where a
        watch has one (s), the supervisor's mode, `scorer`'s score and threshold for every shown
        view, with the tracking channel on its score and threshold (`tracking`), the progress and
        the monitor's latency (s)."""
        clock = {} if arm_time is None else {"arm_time_s": round(arm_time, 4)}
        arm = {} if tracking is None else {TRACKING_SCORE: tracking[0], TRACKING_LIMIT: tracking[1]}
        self.rows.append(
            {
                "step": step,
                **clock,
                "mode": mode.value,
                **{f"{scorer}_{v}": score[v] for v in shown},
                **{f"threshold_{v}": limits.get(v) for v in shown},
                **arm,
                "progress": progress,
                "latency_s": latency,
            }
        )

    def heard(self, at: int, mode: Mode) -> None:
        """The supervisor heard an alarm at log sample `at` and is now in `mode`."""
        self.delivery = at if self.delivery is None else self.delivery
        if mode is Mode.INTERVENING and self.takeover is None:
            self.takeover = at


def _seconds(value: float | None, digits: int = 4) -> float | None:
    return None if value is None else round(value, digits)


def metrics_of(
    config: RunConfig,
    parts: RunParts,
    scenario: Scenario,
    supervisor: Supervisor,
    record: RunRecord,
    fault: str | None,
    flags: dict[str, bool],
) -> dict:
    """`metrics.json` of a finished run: its `supervisor`, `record` and the intervention's `fault`
    (None if it had none)."""
    assert scenario.world is not None
    kind = supervisor.kind  # what acted: the run's intervention, or the watchdog's fallback
    onset = scenario.failure_onset
    alarm = supervisor.alarm_step
    delivered = None if record.delivery is None else record.delivery / PHYSICS_HZ
    false_alarm = alarm is not None and (onset is None or alarm < onset)
    onset_s = None if onset is None else onset * CONTROL_PERIOD
    grasp_losses = [e.step for e in scenario.task.grasp.events if e.kind in ("released", "slipped")]
    consequence = next((s for s in grasp_losses if onset is not None and s >= onset), None)
    stop = stop_of(kind, record, MOTOR_NOTE)
    return {
        "scenario": str(scenario.name),
        "seed": config.seed,
        "intervention": config.intervene,
        "encoder": parts.encoder.identity,
        "encoder_pretrained": parts.encoder.pretrained,
        "encoder_threads": parts.encoder.threads or 1,
        "detected": alarm is not None and not false_alarm,
        "false_alarm": false_alarm,
        "failure_onset_step": onset,
        "alarm_step": alarm,
        "alarm_reason": supervisor.alarm_reason,
        "alarm_delivered_s": _seconds(delivered),
        "monitor_latency_s": config.latency,
        "time_to_detection_s": None
        if delivered is None or onset_s is None
        else _seconds(delivered - onset_s),
        "consequence_step": consequence,
        "lead_time_s": None
        if consequence is None or delivered is None
        else _seconds(consequence * CONTROL_PERIOD - delivered),
        "stop": stop,
        "goals_clipped_to_joint_limits": scenario.world.psm.clipped_goals,
        "intervention_fault": fault,
        "task_success": bool(flags["success"]),
        "recovered": bool(flags["success"]) if kind.hand_off and alarm is not None else None,
        **supervision(supervisor, record.compute),
        "flags": flags,
    }


def stop_of(kind: InterventionKind, record: RunRecord, note: str | None = None) -> dict | None:
    """The stop's metrics (`intervene.motion.stop_metrics`) from the intervention's take-over (the
    alarm's delivery, or a later watchdog fault's under `none`), up to the operator's take-over
    for a hand-off, and whether the motion kept the jerk limit (with `note` where it did not);
    None without an engaged motion (`twin run`, `twin watch`)."""
    if record.takeover is None or kind.motion is None:
        return None
    end = record.settled if kind.hand_off else None
    stop = stop_metrics(record.log, record.takeover, PSM_LIMITS, end)
    stop["jerk_limited"] = kind.jerk_limited
    if not kind.jerk_limited and note is not None:
        stop["note"] = note
    return stop


def supervision(supervisor: Supervisor, compute: list[float]) -> dict:
    """The metrics of what the supervisor did and of the monitor's compute times (s): the final
    mode, the transitions, the median and 95th percentile in ms (`twin run`, `twin watch`)."""
    return {
        "final_mode": supervisor.mode.value,
        "transitions": [
            {"step": t.step, "from": t.source.value, "to": t.target.value, "reason": t.reason}
            for t in supervisor.transitions
        ],
        "monitor_compute_ms": {
            "median": round(float(np.median(compute)) * 1e3, 1) if compute else None,
            "p95": round(float(np.percentile(compute, 95)) * 1e3, 1) if compute else None,
        },
    }


def rest_time(metrics: dict) -> float | None:
    """When the arm came to rest after the alarm (s from the episode's start), or None."""
    stop = metrics["stop"]
    if stop is None or stop["rest_s"] is None:
        return None
    return float(metrics["alarm_delivered_s"] + stop["rest_s"])


def summary(metrics: dict) -> str:
    """The run's metrics as a person reads them."""
    stop = metrics["stop"]
    stopped = ""
    if stop is not None:
        rest = "never at rest" if stop["rest_s"] is None else f"at rest after {stop['rest_s']} s"
        stopped = (
            f", {rest}, tip travel {stop['distance_mm']:.1f} mm, peak deceleration "
            f"{stop['peak_tip_deceleration_m_s2']:.3g} m/s^2, limits "
            + ("kept" if stop["commanded_within_limits"] else "exceeded (commanded)")
        )
    compute, latency = metrics["monitor_compute_ms"], metrics["monitor_latency_s"]
    if isinstance(latency, int | float):
        latency = f"{latency * 1e3:.1f} ms"
    lines = [
        f"scenario        {metrics['scenario']} (seed {metrics['seed']})",
        f"encoder         {metrics['encoder']}"
        + ("" if metrics["encoder_pretrained"] else "  [no pretrained DINOv2 weights]"),
        f"failure onset   step {metrics['failure_onset_step']}",
        f"alarm           step {metrics['alarm_step']} ({metrics['alarm_reason'] or 'none'}), "
        f"delivered at {metrics['alarm_delivered_s']} s (latency {latency})",
        f"time to detect  {metrics['time_to_detection_s']} s"
        + ("  (false alarm: before the onset)" if metrics["false_alarm"] else ""),
        f"intervention    {metrics['intervention']} -> {metrics['final_mode']}{stopped}",
        f"outcome         task {'succeeded' if metrics['task_success'] else 'failed'}"
        + ("" if metrics["recovered"] is None else f", recovered: {metrics['recovered']}"),
        f"monitor compute median {compute['median']} ms, p95 {compute['p95']} ms (wall clock; "
        f"encoder on {metrics['encoder_threads']} thread(s))",
    ]
    return "\n".join(lines)
