"""`twin study offline`: the paper's Table I and its Fig. 3 analog for one task, from a study's
stored rollouts (`lab.rollouts.setup`): calibration successes, held-out successes and the failed
rollouts of every failure mode, each scored by every scorer on every view."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lab.defaults import (
    ALPHA,
)
from lab.report.offline import write_episodes
from lab.rollouts.calibration import MONITOR_VIEWS, thresholds_from
from lab.rollouts.setup import StudySetup
from lab.rollouts.store import Rollout
from lab.rollouts.study import StudyRollouts
from lab.studies.comparison import write_comparison
from lab.tables import write_tables
from monitor.evaluation import auroc, rate_upper_bound
from monitor.normalise import THRESHOLD_KINDS
from monitor.scoring import SCORERS
from scenarios.base import FAILURES
from twin.constants import CONTROL_PERIOD
from twin.encoder import Encoder


def results_folder(setup: StudySetup, modes: list[str] | None) -> Path:
    """Where a study's tables go: `setup.root`, or for a subset of the failure modes its
    subfolder `modes_<a+b>` (the rollouts stay shared)."""
    root = setup.root if modes is None else setup.root / f"modes_{'+'.join(modes)}"
    root.mkdir(parents=True, exist_ok=True)
    return root


def study_offline_run(
    setup: StudySetup,
    per_mode: int,
    nominal: int,
    calibration: int,
    alpha: float = ALPHA,
    modes: list[str] | None = None,
) -> Path:
    """Table I and the Fig. 3 analog for one task, and the episodes its report page shows
    (`lab.report.offline.write_episodes`), in `setup.root` (for a subset of the failure modes, in
    its subfolder `modes_<a+b>`: the rollouts are shared); returns that folder."""
    study = StudyRollouts.gather(setup, per_mode, nominal, calibration, modes)
    root = results_folder(setup, modes)
    by_kind = {}
    for kind in THRESHOLD_KINDS:
        by_kind[kind] = thresholds = thresholds_from(study.calibration, alpha, kind)
        write_table(root, setup.task, setup.encoder, alpha, thresholds, study, kind)
        if kind == "episode":
            plot_traces(root / "wrist_traces.png", study.calibration, study.failures, thresholds)
    write_comparison(root / "thresholds", setup.task, setup.encoder, alpha, study)
    write_episodes(root, study, by_kind, setup.encoder, setup.task, alpha)
    return root


def write_table(
    root: Path,
    task: str,
    encoder: Encoder,
    alpha: float,
    thresholds: dict[str, dict[str, float]],
    study: StudyRollouts,
    kind: str = "episode",
) -> None:
    """`table.md/.csv` (detected/total per failure mode and the summary rows, per scorer and
    view) and `time_to_detection.md/.csv` (median seconds from onset to alarm per mode), for the
    `kind` of threshold (`progress`: `table_progress.md`, ...).

    A rollout counts as detected when its score exceeds the threshold at least once (the paper's
    rule, also before the onset); the time to detection counts only alarms at or after it. The
    nominal seeds the controller failed on its own get their own row, left out of FDR and FAR."""
    cal, held, failures = study.calibration, study.held_out, study.failures
    pairs = [(s, v) for s in SCORERS for v in MONITOR_VIEWS]
    header = ["failure mode"] + [f"{s} {v}" for s, v in pairs]

    def detected(rollouts: list[Rollout], pair: tuple[str, str]) -> int:
        return sum(r.peak(*pair, kind) > thresholds[pair[0]][pair[1]] for r in rollouts)

    def median_ttd(rollouts: list[Rollout], pair: tuple[str, str]) -> str:
        steps = [r.steps_to_alarm(*pair, thresholds[pair[0]][pair[1]], kind) for r in rollouts]
        known = [k for k in steps if k is not None]
        return f"{np.median(known) * CONTROL_PERIOD:.1f} s ({len(known)})" if known else "-"

    failed = [r for rollouts, _ in failures.values() for r in rollouts]

    def sensing(mode: str) -> str:
        name = f"{task}/{mode}"
        blind = name in FAILURES and FAILURES.get(name).sensing
        return "; sensing: failed from its onset, whatever the task did" if blind else ""

    rows = [
        [f"{mode} ({len(rollouts)} failed of {attempted} run{sensing(mode)})"]
        + [f"{detected(rollouts, p)}/{len(rollouts)}" for p in pairs]
        for mode, (rollouts, attempted) in failures.items()
    ]
    own = study.nominal_failed
    rows.append(
        [
            f"nominal, failed by itself (no failure injected; {len(own)} of "
            f"{study.held_out_tried} run)"
        ]
        + [f"{detected(own, p)}/{len(own)}" for p in pairs]
    )
    alarms = {p: detected(held, p) for p in pairs}
    rows.append(["no failure (false alarms)"] + [f"{alarms[p]}/{len(held)}" for p in pairs])
    rows.append(
        ["FAR, 95% upper bound (Clopper-Pearson)"]
        + [f"{100 * rate_upper_bound(alarms[p], len(held)):.1f}%" if held else "-" for p in pairs]
    )
    rows.append(
        ["FDR overall"] + [f"{100 * detected(failed, p) / max(len(failed), 1):.1f}%" for p in pairs]
    )
    rows.append(["median time to detection (rollouts)"] + [median_ttd(failed, p) for p in pairs])
    rows.append(
        ["AUROC, failed vs held-out peaks"]
        + [
            f"{auroc([r.peak(*p, kind) for r in held], [r.peak(*p, kind) for r in failed]):.3f}"
            if held and failed
            else "-"
            for p in pairs
        ]
    )
    identity = f"Encoder: {encoder.identity}" + (
        ""
        if encoder.pretrained
        else " (no pretrained DINOv2 weights: seeded random initialisation)"
    )
    suffix = "" if kind == "episode" else f"_{kind}"
    title = [
        f"# Offline failure detection: {task}, {kind} threshold",
        "",
        identity,
        f"Calibration: {len(cal)} successful rollouts (of {study.calibration_tried} run), "
        f"alpha = {alpha}; held-out successes: {len(held)} (of {study.held_out_tried} run).",
    ]
    write_tables(root / f"table{suffix}", title, header, rows)
    ttd_rows = [
        [mode] + [median_ttd(rollouts, p) for p in pairs]
        for mode, (rollouts, _) in failures.items()
    ]
    ttd_title = [
        f"# Time to detection: {task}, {kind} threshold",
        "",
        identity,
        "Median seconds from the failure's onset to the first score above the threshold at or "
        "after it (in brackets: how many rollouts have both); rollouts that failed before the "
        "failure was injected have no onset and are left out.",
    ]
    write_tables(root / f"time_to_detection{suffix}", ttd_title, header, ttd_rows)


def plot_traces(path: Path, cal: list[Rollout], failures: dict, thresholds: dict) -> None:  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SCORERS), figsize=(4 * len(SCORERS), 3.2))
    for ax, scorer in zip(axes, SCORERS, strict=True):
        for r in cal:
            ax.plot(r.scores[scorer]["wrist"], "b--", lw=0.8, alpha=0.6)
        for rollouts, _ in failures.values():
            for r in rollouts[:2]:
                ax.plot(r.scores[scorer]["wrist"], "r-", lw=1.0, alpha=0.8)
        ax.axhline(thresholds[scorer]["wrist"], color="gray", ls="-.")
        ax.set_title(f"{scorer} (wrist)")
        ax.set_xlabel("step")
        ax.set_yscale("log")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
