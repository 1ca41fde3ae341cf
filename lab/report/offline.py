"""The report page of an offline study (`twin study offline`): Table I for both threshold kinds with
each mode's cells linking to its episodes, the score traces per mode against the calibration band
(the paper's Fig. 3 layout, wrist view), and per episode a row (seed, outcome, detected, time to
detection) that shows its trace.

The study keeps what the page needs beside its tables (`write_episodes`): `episodes.json` (each
rollout's group, seed, outcome, onset, and per threshold kind, scorer and view whether it alarmed
and the steps from the onset to the alarm; the thresholds) and `traces.npz` (each rollout's scores
as each threshold kind is calibrated on them, `(views, T)` per kind and scorer), so the page can be
made again from the folder alone."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from lab.report.page import Link, csv_table, escape, image, rows_table, shown_viewer, write_page
from lab.rollouts.calibration import MONITOR_VIEWS
from lab.rollouts.study import StudyRollouts
from lab.settings import SupervisionSettings
from lab.stored import StoredFileError, read_json, reading, write_json
from monitor.normalise import THRESHOLD_KINDS
from monitor.scoring import SCORERS
from twin.constants import CONTROL_PERIOD
from twin.encoder import Encoder

EPISODES = "episodes.json"
TRACES = "traces.npz"
FIGURES = "report"
"""The page's own plots, in a subfolder of the study's results."""
REMEDY = "run the study again to write it"
VIEW = "wrist"
"""The view the per-mode figures show (the paper's Fig. 3)."""
NOMINAL_GROUPS = ("calibration", "held_out", "nominal_failed")
"""The groups of nominal seeds, beside one group per failure mode (named by the mode)."""


def write_episodes(
    root: Path,
    study: StudyRollouts,
    thresholds: dict[str, dict[str, dict[str, float]]],
    encoder: Encoder,
    task: str,
    alpha: float,
) -> None:
    """`episodes.json` and `traces.npz` in `root` for the study's normalised rollouts and its
    `thresholds[kind][scorer][view]`."""
    nominal = (study.calibration, study.held_out, study.nominal_failed)
    groups = [(g, r) for g, rollouts in zip(NOMINAL_GROUPS, nominal, strict=True) for r in rollouts]
    groups += [(mode, r) for mode, (rollouts, _) in study.failures.items() for r in rollouts]
    episodes, traces = [], {}
    for i, (group, r) in enumerate(groups):
        alarms: dict[str, dict] = {}
        for kind in THRESHOLD_KINDS:
            alarms[kind] = {}
            for s in SCORERS:
                limit = thresholds[kind][s]
                alarms[kind][s] = {
                    v: [r.peak(s, v, kind) > limit[v], r.steps_to_alarm(s, v, limit[v], kind)]
                    for v in MONITOR_VIEWS
                }
                traces[f"{i}/{kind}/{s}"] = np.stack(
                    [r.view_scores(s, v, kind) for v in MONITOR_VIEWS]
                ).astype(np.float32)
        episodes.append(
            {
                "group": group,
                "scenario": r.scenario,
                "seed": r.seed,
                "success": r.success,
                "onset": None if r.failure_onset < 0 else r.failure_onset,
                "alarms": alarms,
            }
        )
    np.savez_compressed(root / TRACES, **traces)  # type: ignore[arg-type]
    record = {
        "task": task,
        "encoder": encoder.identity,
        "pretrained": encoder.pretrained,
        "alpha": alpha,
        "views": list(MONITOR_VIEWS),
        "thresholds": thresholds,
        "episodes": episodes,
    }
    write_json(root / EPISODES, record)


def offline_page(root: Path) -> Path:
    """Write the study's `report.html` (and its plots under `report/`); returns its path."""
    record = read_json(root / EPISODES, REMEDY, ("task", "thresholds", "episodes", "views"))
    with reading(root / TRACES, REMEDY), np.load(root / TRACES) as stored:
        traces = {key: stored[key] for key in stored.files}
    episodes, views = record["episodes"], record["views"]
    if VIEW not in views:
        raise StoredFileError(f"{root / EPISODES} has no {VIEW} view; {REMEDY}")
    figures = root / FIGURES
    (figures / "episodes").mkdir(parents=True, exist_ok=True)
    default = SupervisionSettings()
    modes = list(dict.fromkeys(e["group"] for e in episodes if e["group"] not in NOMINAL_GROUPS))
    weights = "" if record["pretrained"] else " (no pretrained DINOv2 weights: seeded random init)"
    calibration = sum(e["group"] == "calibration" for e in episodes)
    body = [
        f"<p>Encoder {escape(record['encoder'])}{weights}; alpha {record['alpha']}; "
        f"{calibration} calibration successes. Click an episode's row to see its trace.</p>"
    ]
    for kind in THRESHOLD_KINDS:
        suffix = "" if kind == "episode" else f"_{kind}"
        body.append(f"<h2>Table I, {escape(kind)} threshold</h2>")
        body.append(csv_table(root / f"table{suffix}.csv", _mode_link(modes)))
        body.append("<details><summary>Median time to detection per mode</summary>")
        body.append(csv_table(root / f"time_to_detection{suffix}.csv", _mode_link(modes)))
        body.append("</details>")
    body.append(f"<h2>Score traces per mode, {VIEW} view</h2>")
    body.append(
        "<p class='note'>Blue: the calibration successes (their range per step shaded); red: "
        "each mode's failed rollouts; dash-dot: the threshold.</p>"
    )
    for kind in THRESHOLD_KINDS:
        for scorer in SCORERS:
            name = f"{FIGURES}/modes_{kind}_{scorer}.png"
            _plot_modes(root / name, episodes, traces, record, modes, kind, scorer)
            caption = f"{scorer}, {kind} threshold"
            opened = " open" if scorer == default.scorer else ""
            body.append(
                f"<details{opened}><summary>{escape(caption)}</summary>"
                f"{image(name, caption)}</details>"
            )
    shown = []
    for i, e in enumerate(episodes):
        name = f"{FIGURES}/episodes/{e['group']}_{e['seed']}.png"
        _plot_episode(root / name, e, i, traces, record["thresholds"], default.view, views)
        shown.append(name)
    body.append(_episode_tables(episodes, shown, modes, default))
    return write_page(root, f"Offline study: {record['task']}", "\n".join(body))


def _mode_link(modes: list[str]) -> Link:
    """Link every cell of a mode's row (its first cell starts with the mode) to its episodes."""

    def link(row: Sequence[object], column: int) -> str | None:
        del column
        first = str(row[0])
        if first.startswith("nominal, failed by itself"):
            return "#episodes-nominal_failed"
        if first.startswith("no failure"):
            return "#episodes-held_out"
        mode = first.split(" ")[0]
        return f"#episodes-{mode}" if mode in modes else None

    return link


def _episode_tables(episodes: list[dict], shown: list[str], modes: list[str], default) -> str:  # type: ignore[no-untyped-def]
    """Per group a table of its episodes; each row shows its trace in the viewer."""
    scorer, view = default.scorer, default.view
    header = ["seed", "outcome", "onset step"] + [
        f"{scorer} {view}, {kind}: alarm (TTD s)" for kind in THRESHOLD_KINDS
    ]
    sections = []
    for group in ["held_out", "nominal_failed", *modes, "calibration"]:
        members = [(e, shown[i]) for i, e in enumerate(episodes) if e["group"] == group]
        if not members:
            continue
        rows = []
        for e, src in members:
            onset = "-" if e["onset"] is None else e["onset"]
            cells = [e["seed"], "success" if e["success"] else "failed", onset]
            for kind in THRESHOLD_KINDS:
                alarmed, steps = e["alarms"][kind][scorer][view]
                ttd = "" if steps is None else f" ({steps * CONTROL_PERIOD:.1f} s)"
                cells.append(("alarm" if alarmed else "none") + ttd)
            caption = f"{group} seed {e['seed']}"
            rows.append(
                f"<tr data-show='{escape(src)}' data-caption='{escape(caption)}'>"
                + "".join(f"<td>{escape(c)}</td>" for c in cells[:1])
                + f"<td><a href='{escape(src)}'>{escape(cells[1])}</a></td>"
                + "".join(f"<td>{escape(c)}</td>" for c in cells[2:])
                + "</tr>"
            )
        sections.append(
            f"<h3 id='episodes-{escape(group)}'>{escape(group.replace('_', ' '))}</h3>"
            + rows_table(header, rows)
        )
    first = next(
        (e for e in episodes if e["group"] not in NOMINAL_GROUPS), episodes[0] if episodes else None
    )
    viewer = (
        shown_viewer(shown[episodes.index(first)], f"{first['group']} seed {first['seed']}")
        if first
        else "<p class='note'>No episodes.</p>"
    )
    return (
        "<h2>Episodes</h2><div class='split'><div>"
        + "".join(sections)
        + f"</div><div id='viewer'>{viewer}</div></div>"
    )


def _stack(traces: list[np.ndarray]) -> np.ndarray:
    """Ragged `(T_i,)` traces NaN-padded to `(N, max T)`."""
    out = np.full((len(traces), max(len(t) for t in traces)), np.nan)
    for k, t in enumerate(traces):
        out[k, : len(t)] = t
    return out


def _plot_modes(path, episodes, traces, record, modes, kind, scorer) -> None:  # type: ignore[no-untyped-def]
    """One panel per failure mode: the calibration successes' band (min to max per step), the
    mode's failed rollouts in red, the threshold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    v, thresholds = record["views"].index(VIEW), record["thresholds"]
    calibration = [
        traces[f"{i}/{kind}/{scorer}"][v]
        for i, e in enumerate(episodes)
        if e["group"] == "calibration"
    ]
    columns = min(4, max(len(modes), 1))
    lines = -(-max(len(modes), 1) // columns)
    fig, axes = plt.subplots(lines, columns, figsize=(3.6 * columns, 2.6 * lines), squeeze=False)
    band = _stack(calibration) if calibration else None
    for ax, mode in zip(axes.flat, modes, strict=False):
        if band is not None:
            steps = np.arange(band.shape[1])
            with warnings.catch_warnings():  # steps before every rollout's first full window
                warnings.simplefilter("ignore", RuntimeWarning)
                low, high = np.nanmin(band, axis=0), np.nanmax(band, axis=0)
            ax.fill_between(steps, low, high, color="tab:blue", alpha=0.2, lw=0)
            for trace in band:
                ax.plot(steps, trace, "b--", lw=0.6, alpha=0.6)
        for i, e in enumerate(episodes):
            if e["group"] == mode:
                ax.plot(traces[f"{i}/{kind}/{scorer}"][v], "r-", lw=0.9, alpha=0.8)
        ax.axhline(thresholds[kind][scorer][VIEW], color="gray", ls="-.", lw=1.0)
        ax.set_title(mode, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_xlabel("step", fontsize=7)
    for ax in list(axes.flat)[len(modes) :]:
        ax.axis("off")
    fig.suptitle(f"{scorer}, {VIEW} view, {kind} threshold", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _plot_episode(path, episode, i, traces, thresholds, view, views) -> None:  # type: ignore[no-untyped-def]
    """One episode's scores per scorer (columns) and threshold kind (rows) on `view`, the onset
    and the first alarm at or after it marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    v = views.index(view)  # the stored traces' order of views
    fig, axes = plt.subplots(
        len(THRESHOLD_KINDS),
        len(SCORERS),
        figsize=(2.6 * len(SCORERS), 1.9 * len(THRESHOLD_KINDS)),
        squeeze=False,
    )
    for r, kind in enumerate(THRESHOLD_KINDS):
        for c, scorer in enumerate(SCORERS):
            ax = axes[r, c]
            ax.plot(traces[f"{i}/{kind}/{scorer}"][v], "k-", lw=1.0)
            ax.axhline(thresholds[kind][scorer][view], color="gray", ls="-.", lw=1.0)
            if episode["onset"] is not None:
                ax.axvline(episode["onset"], color="orange", ls="--", lw=1.0)
                steps = episode["alarms"][kind][scorer][view][1]
                if steps is not None:
                    ax.axvline(episode["onset"] + steps, color="red", lw=1.0)
            ax.set_title(f"{scorer}, {kind}", fontsize=7)
            ax.tick_params(labelsize=6)
    fig.suptitle(
        f"{episode['scenario']} seed {episode['seed']} ({view} view): onset orange, alarm red",
        fontsize=8,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)
