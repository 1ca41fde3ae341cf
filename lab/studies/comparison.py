"""The offline study's comparison of threshold kinds on the same stored rollouts: per scorer and
view, the failure detection rate and false alarms of the episode threshold (the paper's) and the
progress threshold, and the false-alarm rate over many random calibration / held-out splits of
the study's successes (its mean and spread: the guarantee, measured)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lab.rollouts.calibration import MONITOR_VIEWS, thresholds_from
from lab.tables import write_tables
from monitor.calibration import conformal_threshold
from monitor.normalise import THRESHOLD_KINDS
from monitor.scoring import SCORERS
from twin.encoder import Encoder

if TYPE_CHECKING:
    from lab.rollouts.study import StudyRollouts

SPLITS = 1000
"""Random calibration / held-out splits of the study's successes for the false-alarm spread."""


def split_false_alarms(
    peaks: np.ndarray, calibration: int, alpha: float, splits: int = SPLITS, seed: int = 0
) -> np.ndarray:
    """`(splits,)` the false-alarm rate on the rest of `peaks` `(n,)` (successes' peaks) of the
    threshold calibrated on `calibration` of them drawn at random, per split."""
    rng = np.random.default_rng(seed)
    rates = np.empty(splits)
    for k in range(splits):
        order = rng.permutation(len(peaks))
        threshold = conformal_threshold(peaks[order[:calibration]], alpha)
        rates[k] = np.mean(peaks[order[calibration:]] > threshold)
    return rates


def write_comparison(
    stem: Path, task: str, encoder: Encoder, alpha: float, study: StudyRollouts
) -> None:
    """`<stem>.md/.csv`: a row per scorer and view, FDR and FAR (held-out) per threshold kind,
    and the mean and standard deviation of the FAR over `SPLITS` splits of all successes."""
    successes = study.calibration + study.held_out
    failed = study.failed
    header = ["scorer", "view"]
    for kind in THRESHOLD_KINDS:
        header += [f"FDR {kind}", f"FAR {kind}", f"FAR {kind}, {SPLITS} splits"]
    rows = []
    thresholds = {k: thresholds_from(study.calibration, alpha, k) for k in THRESHOLD_KINDS}
    for scorer in SCORERS:
        for view in MONITOR_VIEWS:
            row: list[object] = [scorer, view]
            for kind in THRESHOLD_KINDS:
                limit = thresholds[kind][scorer][view]
                found = sum(r.peak(scorer, view, kind) > limit for r in failed)
                alarms = sum(r.peak(scorer, view, kind) > limit for r in study.held_out)
                peaks = np.array([r.peak(scorer, view, kind) for r in successes])
                spread = split_false_alarms(peaks, len(study.calibration), alpha)
                row += [
                    f"{100 * found / max(len(failed), 1):.1f}%",
                    f"{alarms}/{len(study.held_out)}",
                    f"{100 * spread.mean():.1f}% +- {100 * spread.std():.1f}",
                ]
            rows.append(row)
    title = [
        f"# Episode and progress thresholds: {task}",
        "",
        f"Encoder: {encoder.identity}"
        + ("" if encoder.pretrained else " (no pretrained DINOv2 weights)"),
        f"alpha = {alpha}; {len(study.calibration)} calibration and {len(study.held_out)} "
        f"held-out successes, {len(failed)} failed rollouts; the normalisations are fitted on "
        "reference successes of their own seeds. FAR: false alarms on the held-out successes; "
        f"over splits: the calibration drawn at random "
        f"from all {len(successes)} successes, the rest held out, {SPLITS} times (mean +- sd).",
    ]
    write_tables(stem, title, header, rows)
