"""The report page of one run folder (`twin run`, `twin watch`, a study's episode): the video with
each shown view's score trace under it and a cursor that follows the video's time (the onset,
the alarm's delivery and the moment of rest marked), the run's metrics and the stop's figures, the
training curves of the policy and the monitor it used.

Files it adds to the folder: `report.html`, `report_traces.png`, and copies of the artifacts'
training curves (`training_policy*.png`, `training_monitor.png`) so the page keeps them when the
folder is copied."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np

from lab.closed_loop.folder import mark_events, run_events
from lab.closed_loop.record import TRACKING, score_column
from lab.report.page import escape, image, table, trace_block, write_page
from lab.stored import read_json
from lab.train.curves import PLOT as TRAINING_PLOT
from monitor.calibration import JOINT_VIEW
from twin.constants import CONTROL_PERIOD

TRACES = "report_traces.png"
TRACE_X = (0.08, 0.98)
"""The fraction of the traces plot's width its time axis spans (fixed, for the cursor)."""

REMEDY = "run it again to make the folder anew"


def run_page(folder: Path) -> Path:
    """Write the run folder's `report.html` (and its plot); returns its path."""
    config = read_json(folder / "config.json", REMEDY, ("scorer",))
    metrics = read_json(folder / "metrics.json", REMEDY, ("scenario", "stop", "alarm_delivered_s"))
    with (folder / "scores.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    views = [name.removeprefix("threshold_") for name in rows[0] if name.startswith("threshold_")]
    end = len(rows) * CONTROL_PERIOD  # one video frame per control step
    _plot_traces(folder / TRACES, config["scorer"], views, rows, metrics, end)
    video = (folder / "episode.mp4").exists()
    body = [_heading(config, metrics, video)]
    if video:
        body.append(
            "<div class='player'><video id='run-video' src='episode.mp4' controls "
            "preload='auto' muted></video>"
            + trace_block(TRACES, "score traces", "run-video", TRACE_X, end)
            + "</div>"
        )
        body.append(_seek_buttons(metrics))
    else:
        body.append("<p class='note'>No video was kept for this episode.</p>")
        body.append(image(TRACES, "score traces"))
    body.append("<h2>Summary</h2>" + _scalars(metrics))
    if metrics["stop"] is not None:
        body.append("<h2>The stop</h2>" + _scalars(metrics["stop"]))
    if (folder / "scores.png").exists():
        body.append("<h2>Scores and the tool tip's speed</h2>" + image("scores.png", "scores"))
    body.append(_training(folder, config))
    files = ["config.json", "metrics.json", "scores.csv", "episode.mp4", "scores.png"]
    links = " · ".join(f"<a href='{f}'>{f}</a>" for f in files if (folder / f).exists())
    body.append(f"<h2>Files</h2><p>{links}</p>")
    title = f"Run: {metrics['scenario']}" + (
        "" if config.get("seed") is None else f" seed {config['seed']}"
    )
    return write_page(folder, f"{title}, {config.get('intervene', 'watch')}", "\n".join(body))


def _heading(config: dict, metrics: dict, video: bool) -> str:
    weights = "" if metrics.get("encoder_pretrained") else " (no pretrained DINOv2 weights)"
    return (
        f"<p>Policy: {escape(config.get('policy', '-'))}; scorer {escape(config['scorer'])}, "
        f"alarm view {escape(config.get('view', '-'))}, threshold "
        f"{escape(config.get('threshold', '-'))}; encoder {escape(metrics.get('encoder', '-'))}"
        f"{weights}.{' Click the plot to move the video there.' if video else ''}</p>"
    )


def _seek_buttons(metrics: dict) -> str:
    buttons = [
        f"<button data-seek='{t:.3f}' data-video='run-video'>{escape(name)} ({t:.2f} s)</button>"
        for name, t in run_events(metrics)
    ]
    return "<p>Go to: " + " ".join(buttons) + "</p>" if buttons else ""


def _scalars(record: dict) -> str:
    """The record's numbers, words and flags as a two-column table (`-` for none)."""
    rows = [
        [name, "-" if value is None else value]
        for name, value in record.items()
        if not isinstance(value, dict | list)
    ]
    return table(["", "value"], rows)


def _training(folder: Path, config: dict) -> str:
    """Copies of the training curves of the artifacts the run used, and their section."""
    artifacts = config.get("artifacts", {})
    shown = []
    for role in ("policy", "monitor"):
        where = Path(artifacts.get(role, ""))
        curves = sorted(where.glob(f"**/{TRAINING_PLOT}")) if where.is_dir() else []
        for k, curve in enumerate(curves):
            name = f"training_{role}{'' if len(curves) == 1 else f'_{k}'}.png"
            shutil.copyfile(curve, folder / name)
            label = f"{role}: {curve.parent.relative_to(where.parent)}"
            shown.append(f"<h3>{escape(label)}</h3>" + image(name, f"{role} training curve"))
    if not shown:
        return (
            "<h2>Training curves</h2><p class='note'>None: the policy is scripted, or the "
            "artifacts were made before training curves were kept.</p>"
        )
    return "<h2>Training curves</h2>" + "".join(shown)


def _plot_traces(  # type: ignore[no-untyped-def]
    path: Path, scorer: str, views: list[str], rows: list[dict], metrics: dict, end: float
):
    """One panel per shown view: `scorer`'s score and the threshold against time, 0 to `end` s
    over `TRACE_X` of the width, the run's events marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def column(name: str) -> np.ndarray:
        return np.array([float(r[name]) if r[name] not in ("", "None") else np.nan for r in rows])

    times = np.array([int(r["step"]) for r in rows]) * CONTROL_PERIOD
    fig, axes = plt.subplots(
        len(views), 1, figsize=(11, 1.9 * len(views)), sharex=True, squeeze=False
    )
    for ax, view in zip(axes[:, 0], views, strict=True):
        own = view == TRACKING
        label = "tracking score" if own else f"{scorer} score"
        ax.plot(times, column(score_column(scorer, view)), "k-", lw=1.2, label=label)
        ax.plot(times, column(f"threshold_{view}"), color="gray", ls="-.", label="threshold")
        mark_events(ax, metrics)
        names = {JOINT_VIEW: "both views", TRACKING: "arm tracking"}
        ax.set_ylabel(names.get(view, f"{view} view"), fontsize=8)
        ax.set_xlim(0.0, end)
    axes[0, 0].legend(fontsize=7, loc="upper left", ncol=5)
    axes[-1, 0].set_xlabel("time (s)")
    fig.subplots_adjust(left=TRACE_X[0], right=TRACE_X[1], top=0.95, bottom=0.2 / len(views) + 0.1)
    fig.savefig(path, dpi=100)
    plt.close(fig)
