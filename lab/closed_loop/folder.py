"""The run folder of `twin run`, `twin watch` and an online study's episode: `config.json`
(enough to replay the run), `scores.csv`, `episode.mp4` with its annotated frames, `scores.png`
and, last, `metrics.json` (`lab.closed_loop.record`).

    runs/<date>/<time>_<scenario>_<intervention>/  config.json  metrics.json  scores.csv
                                                   scores.png   episode.mp4
"""

from __future__ import annotations

import csv
import json
from dataclasses import asdict

import cv2
import numpy as np

from intervene.motion import derivative
from intervene.supervisor import Mode
from lab.closed_loop.record import (
    TRACKING,
    TRACKING_SCORE,
    RunRecord,
    rest_time,
    score_column,
)
from lab.stored import write_json
from monitor.calibration import JOINT_VIEW
from twin.constants import CAMERA_NAMES, CONTROL_PERIOD
from twin.video import side_by_side, write_mp4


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
