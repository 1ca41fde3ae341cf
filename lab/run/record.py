"""The run record of `twin run`: the metrics, `scores.csv`, `scores.png`, `episode.mp4`,
`config.json` (enough to replay the run), and the summary printed for a person.

    runs/<date>/<time>_<scenario>_<intervention>/  config.json  metrics.json  scores.csv
                                                   scores.png   episode.mp4
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict
from typing import TYPE_CHECKING

import cv2
import numpy as np

from intervene.supervisor import Mode
from monitor.calibration import JOINT_VIEW
from scenarios import Scenario
from twin.constants import (
    ACCELERATION_LIMITS,
    CAMERA_NAMES,
    CONTROL_PERIOD,
    JERK_LIMITS,
    PHYSICS_HZ,
    VELOCITY_LIMITS,
)
from twin.video import side_by_side, write_mp4

if TYPE_CHECKING:
    from lab.run.config import RunConfig, RunParts
    from lab.run.supervised import SupervisedDriver


def metrics_of(
    config: RunConfig,
    parts: RunParts,
    scenario: Scenario,
    driver: SupervisedDriver,
    flags: dict[str, bool],
) -> dict:
    """`metrics.json` of a finished run."""
    supervisor, record = driver.supervisor, driver.record
    latencies, tip_path, setpoints = record.latencies, record.tip_path, record.setpoints
    rest_step = record.rest_step
    onset = scenario.failure_onset
    alarm = supervisor.alarm_step
    ttd = None if alarm is None or onset is None else alarm - onset
    grasp_losses = [e.step for e in scenario.task.grasp.events if e.kind in ("released", "slipped")]
    consequence = next((s for s in grasp_losses if onset is not None and s >= onset), None)
    travel = None
    if alarm is not None:
        path = np.array(tip_path[alarm:])
        travel = (
            float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum() * 1e3)
            if len(path) > 1
            else 0.0
        )
    peaks = {}
    if setpoints:
        vel = np.array([s.velocity for s in setpoints])
        acc = np.array([s.acceleration for s in setpoints])
        jerk = np.diff(acc, axis=0) * PHYSICS_HZ if len(acc) > 1 else np.zeros_like(acc)
        peaks = {
            "peak_velocity_fraction": float(np.max(np.abs(vel) / VELOCITY_LIMITS)),
            "peak_acceleration_fraction": float(np.max(np.abs(acc) / ACCELERATION_LIMITS)),
            "peak_jerk_fraction": float(np.max(np.abs(jerk) / JERK_LIMITS)) if len(jerk) else 0.0,
        }
    false_alarm = alarm is not None and (onset is None or alarm < onset)
    return {
        "scenario": str(scenario.name),
        "seed": config.seed,
        "intervention": config.intervene,
        "encoder": parts.encoder.identity,
        "encoder_pretrained": parts.encoder.pretrained,
        "detected": alarm is not None and not false_alarm,
        "false_alarm": false_alarm,
        "failure_onset_step": onset,
        "alarm_step": alarm,
        "alarm_reason": supervisor.alarm_reason,
        "time_to_detection_steps": ttd,
        "time_to_detection_s": None if ttd is None else round(ttd * CONTROL_PERIOD, 3),
        "consequence_step": consequence,
        "lead_time_s": None
        if consequence is None or alarm is None
        else round((consequence - alarm) * CONTROL_PERIOD, 3),
        "time_to_rest_s": None
        if rest_step is None or alarm is None
        else round((rest_step - alarm) * CONTROL_PERIOD, 3),
        "tool_tip_travel_after_alarm_mm": travel,
        **peaks,
        "task_success": bool(flags["success"]),
        "recovered": bool(flags["success"])
        if config.intervene == "handoff" and alarm is not None
        else None,
        "final_mode": supervisor.mode.value,
        "transitions": [
            {"step": t.step, "from": t.source.value, "to": t.target.value, "reason": t.reason}
            for t in supervisor.transitions
        ],
        "monitor_latency_ms": {
            "median": round(float(np.median(latencies)) * 1e3, 1) if latencies else None,
            "p95": round(float(np.percentile(latencies, 95)) * 1e3, 1) if latencies else None,
        },
        "flags": flags,
    }


def annotate(obs, scorer, score, limits, supervisor, shown) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Both views side by side with each shown view's score (and threshold) below them and, once
    the supervisor left NOMINAL, an alarm banner."""
    frame = side_by_side(obs[f"observation.images.{v}"] for v in CAMERA_NAMES)
    strip = np.full((40, frame.shape[1], 3), 255, dtype=np.uint8)
    for i, view in enumerate(shown):
        value = score[view]
        text = (
            f"{scorer} {view}: "
            + ("-" if value is None else f"{value:.3g}")
            + (f" / {limits[view]:.3g}" if view in limits else "")
        )
        cv2.putText(
            strip,
            text,
            (6 + frame.shape[1] * i // len(shown), 25),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.42,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    image = np.concatenate([frame, strip], axis=0)
    if supervisor.mode is not Mode.NOMINAL:
        cv2.rectangle(image, (0, 0), (image.shape[1], 22), (200, 0, 0), -1)
        label = f"ALARM step {supervisor.alarm_step} - {supervisor.mode.value}"
        cv2.putText(
            image, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
        )
    return image


def write_run(out, config, parts, metrics, record, limits, shown) -> None:  # type: ignore[no-untyped-def]
    """The run folder: `config.json`, `metrics.json`, `scores.csv`, `episode.mp4`, `scores.png`."""
    rows, frames = record.rows, record.frames
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(
        json.dumps(
            {**asdict(config), "artifacts": parts.artifacts, "thresholds": parts.thresholds},
            indent=2,
        )
    )
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    with (out / "scores.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    write_mp4(out / "episode.mp4", frames, fps=1.0 / CONTROL_PERIOD)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(shown), figsize=(5 * len(shown), 3.2), sharex=True)
    for ax, view in zip(axes, shown, strict=True):
        values = [
            np.nan if r[f"{config.scorer}_{view}"] is None else r[f"{config.scorer}_{view}"]
            for r in rows
        ]
        ax.plot(values, "k-", lw=1.2, label=f"{config.scorer} score")
        if view in limits:
            ax.axhline(limits[view], color="gray", ls="-.", label="threshold")
        if metrics["failure_onset_step"] is not None:
            ax.axvline(
                metrics["failure_onset_step"], color="orange", ls="--", label="failure onset"
            )
        if metrics["alarm_step"] is not None:
            ax.axvline(metrics["alarm_step"], color="red", ls="-", label="alarm")
        ax.set_title("both views (joint)" if view == JOINT_VIEW else f"{view} view")
        ax.set_xlim(0, len(rows))
        ax.set_xlabel("control step (0.1 s)")
    axes[0].legend(fontsize=7)
    fig.suptitle(
        f"{metrics['scenario']} seed {config.seed}, {config.intervene}; {parts.encoder.identity}",
        fontsize=8,
    )
    fig.tight_layout()
    fig.savefig(out / "scores.png", dpi=100)
    plt.close(fig)


def summary(metrics: dict) -> str:
    lines = [
        f"scenario        {metrics['scenario']} (seed {metrics['seed']})",
        f"encoder         {metrics['encoder']}"
        + ("" if metrics["encoder_pretrained"] else "  [no pretrained DINOv2 weights]"),
        f"failure onset   step {metrics['failure_onset_step']}",
        f"alarm           step {metrics['alarm_step']} ({metrics['alarm_reason'] or 'none'})",
        f"time to detect  {metrics['time_to_detection_s']} s"
        + ("  (false alarm: before the onset)" if metrics["false_alarm"] else ""),
        f"intervention    {metrics['intervention']} -> {metrics['final_mode']}"
        + (
            f", at rest after {metrics['time_to_rest_s']} s, tip travel "
            f"{metrics['tool_tip_travel_after_alarm_mm']:.1f} mm"
            if metrics["time_to_rest_s"] is not None
            else ""
        ),
        f"outcome         task {'succeeded' if metrics['task_success'] else 'failed'}"
        + ("" if metrics["recovered"] is None else f", recovered: {metrics['recovered']}"),
        f"monitor latency median {metrics['monitor_latency_ms']['median']} ms, "
        f"p95 {metrics['monitor_latency_ms']['p95']} ms",
    ]
    return "\n".join(lines)
