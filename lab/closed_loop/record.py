"""The run record of `twin run`: the metrics, `scores.csv`, `scores.png`, `episode.mp4`,
`config.json` (enough to replay the run), and the summary printed for a person.

    runs/<date>/<time>_<scenario>_<intervention>/  config.json  metrics.json  scores.csv
                                                   scores.png   episode.mp4

Times are simulated seconds from the episode's start; the alarm acts when it is delivered (its
scored step plus the monitor's latency), and the stop is measured at physics resolution
(`intervene.motion`) from the delivery to rest.
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np

from intervene.controllers import JointLimits
from intervene.interventions import InterventionKind
from intervene.motion import MotionLog, derivative, stop_metrics
from intervene.supervisor import Mode, Supervisor
from lab.stored import write_json
from monitor.calibration import JOINT_VIEW
from scenarios import Scenario
from twin.constants import (
    ACCELERATION_LIMITS,
    CAMERA_NAMES,
    CONTROL_PERIOD,
    JERK_LIMITS,
    JOINT_LOWER,
    JOINT_UPPER,
    PHYSICS_HZ,
    VELOCITY_LIMITS,
)
from twin.video import side_by_side, write_mp4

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


def annotate(obs, scorer, score, limits, supervisor, shown, delivered=None) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Both views side by side with one caption line per shown view (its score and threshold)
    below them and, once the supervisor left NOMINAL, an alarm banner with the alarm's scored
    step and its delivery time `delivered` (s)."""
    frame = side_by_side(obs[f"observation.images.{v}"] for v in CAMERA_NAMES)
    line = 18
    strip = np.full((6 + line * len(shown), frame.shape[1], 3), 255, dtype=np.uint8)
    for i, view in enumerate(shown):
        value = score[view]
        text = (
            f"{scorer} {'both views' if view == JOINT_VIEW else view + ' view'}: "
            + ("-" if value is None else f"{value:.4g}")
            + (f"  (threshold {limits[view]:.4g})" if view in limits else "")
        )
        cv2.putText(
            strip,
            text,
            (6, line * (i + 1)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    image = np.concatenate([frame, strip], axis=0)
    if supervisor.mode is not Mode.NOMINAL:
        cv2.rectangle(image, (0, 0), (image.shape[1], 22), (200, 0, 0), -1)
        when = "" if delivered is None else f", delivered {delivered:.3f} s"
        label = f"ALARM step {supervisor.alarm_step}{when} - {supervisor.mode.value}"
        cv2.putText(
            image, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
        )
    return image


def _mark_rest(frames: list[np.ndarray], rest_step: int | None) -> list[np.ndarray]:
    """The frames from the control step the arm came to rest marked `AT REST`, on a green tab
    under the alarm banner's right end."""
    if rest_step is None:
        return frames
    marked = []
    for k, frame in enumerate(frames):
        if k >= rest_step:
            frame = frame.copy()
            width = frame.shape[1]
            cv2.rectangle(frame, (width - 80, 22), (width, 42), (0, 140, 0), -1)
            cv2.putText(
                frame,
                "AT REST",
                (width - 74, 37),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.5,
                (255, 255, 255),
                1,
                cv2.LINE_AA,
            )
        marked.append(frame)
    return marked


def write_run(out, config, parts, metrics, record: RunRecord, limits, shown) -> None:  # type: ignore[no-untyped-def]
    """The run folder: `config.json`, `scores.csv`, `episode.mp4` and `scores.png` (when frames
    were kept: a branched episode keeps them only when its video is asked for), and last
    `metrics.json` (an online study takes a folder with it for a finished episode)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(
        json.dumps(
            {**asdict(config), "artifacts": parts.artifacts, "thresholds": parts.thresholds},
            indent=2,
        )
    )
    with (out / "scores.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(record.rows[0]))
        writer.writeheader()
        writer.writerows(record.rows)
    rest_s = rest_time(metrics)
    rest_step = None if rest_s is None else int(rest_s / CONTROL_PERIOD)
    if record.frames:
        write_mp4(
            out / "episode.mp4", _mark_rest(record.frames, rest_step), fps=1.0 / CONTROL_PERIOD
        )
        _plot(out / "scores.png", config, parts, metrics, record, limits, shown, rest_s)
    write_json(out / "metrics.json", metrics)  # last: a folder with it is a finished run


def rest_time(metrics: dict) -> float | None:
    """When the arm came to rest after the alarm (s from the episode's start), or None."""
    stop = metrics["stop"]
    if stop is None or stop["rest_s"] is None:
        return None
    return float(metrics["alarm_delivered_s"] + stop["rest_s"])


def _plot(path, config, parts, metrics, record, limits, shown, rest_s) -> None:  # type: ignore[no-untyped-def]
    """Each shown view's score with its threshold, the onset, the alarm's delivery and the
    moment of rest (in seconds), and the tool tip's speed around the stop."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    delivered = metrics["alarm_delivered_s"]
    tracked = bool(record.rows) and TRACKING_SCORE in record.rows[0]
    views = (*shown, TRACKING) if tracked else shown
    panels = len(views) + (delivered is not None)
    fig, axes = plt.subplots(1, panels, figsize=(5 * panels, 3.2))
    times = np.array([r["step"] for r in record.rows]) * CONTROL_PERIOD

    def series(name: str) -> list[float]:
        return [np.nan if r[name] is None else r[name] for r in record.rows]

    for ax, view in zip(axes, views, strict=False):
        own = view == TRACKING
        label = "tracking score" if own else f"{config.scorer} score"
        ax.plot(times, series(score_column(config.scorer, view)), "k-", lw=1.2, label=label)
        if own or view in limits:  # per step: a progress threshold follows the step's progress
            kind = "tracking" if own else config.threshold
            ax.plot(
                times, series(f"threshold_{view}"), color="gray", ls="-.", label=f"{kind} threshold"
            )
        mark_events(ax, metrics)
        title = {JOINT_VIEW: "both views (joint)", TRACKING: "arm tracking"}
        ax.set_title(title.get(view, f"{view} view"))
        ax.set_xlabel("time (s)")
    axes[0].legend(fontsize=7)
    if delivered is not None:
        ax = axes[-1]
        tip, rate = np.array(record.log.tip), record.log.rate
        speed = np.linalg.norm(derivative(tip, 1, rate), axis=1) * 1e3
        t = np.arange(1, len(tip)) / rate
        window = (t > delivered - 0.5) & (t < (rest_s or t[-1]) + 0.5)
        ax.plot(t[window], speed[window], "b-", lw=1.0)
        mark_events(ax, metrics)
        if window.any():
            ax.set_xlim(t[window][0], t[window][-1])
        ax.set_title("tool-tip speed around the stop")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("mm/s")
    latency = (
        config.latency if isinstance(config.latency, str) else f"{config.latency * 1e3:.1f} ms"
    )
    seed = "" if config.seed is None else f" seed {config.seed}"  # a watched arm has none
    fig.suptitle(
        f"{metrics['scenario']}{seed}, {config.intervene}, monitor latency "
        f"{latency}; {parts.encoder.identity}",
        fontsize=8,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


EVENT_STYLES = {
    "failure onset": ("orange", "--"),
    "alarm delivered": ("red", "-"),
    "at rest": ("green", ":"),
}
"""How a plot marks each of a run's events: colour and line style."""


def run_events(metrics: dict) -> list[tuple[str, float]]:
    """The failure's onset, the alarm's delivery and the moment of rest, those that happened, as
    `(name, s from the episode's start)`."""
    onset = metrics["failure_onset_step"]
    found = [
        ("failure onset", None if onset is None else onset * CONTROL_PERIOD),
        ("alarm delivered", metrics["alarm_delivered_s"]),
        ("at rest", rest_time(metrics)),
    ]
    return [(name, float(t)) for name, t in found if t is not None]


def mark_events(ax, metrics: dict) -> None:  # type: ignore[no-untyped-def]
    """The run's events (`run_events`) as vertical lines."""
    for name, t in run_events(metrics):
        color, style = EVENT_STYLES[name]
        ax.axvline(t, color=color, ls=style, label=name)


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
