"""`twin calibrate`: conformal thresholds from successful rollouts, per threshold kind (`episode`,
`progress`), with how scores are normalised for each (fitted on reference successes, disjoint from
the calibration's: `lab.rollouts.progress`), kept beside the monitor.

Thresholds are kept for every alarm statistic (`monitor.statistics`: the paper's rule under
`thresholds`, the others under `statistics`). `thresholds_<driver>.json`
(`lab.driving.Driving.label`) records the key of the rollouts it was
calibrated on, so thresholds of weights that were retrained since are recognised as stale
(`stale_thresholds`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lab.defaults import (
    ALPHA,
    CALIBRATION_SEEDS,
    REFERENCE_EPISODES,
    REFERENCE_SEEDS,
)
from lab.paths import rollout_key, thresholds_path
from lab.rollouts.progress import PROGRESS_FILE
from lab.rollouts.setup import StudySetup
from lab.rollouts.store import Rollout
from lab.stored import read_json, write_json
from monitor.calibration import JOINT_VIEW, conformal_threshold
from monitor.normalise import THRESHOLD_KINDS, Normalisation
from monitor.scoring import SCORERS
from monitor.statistics import DEFAULT_STATISTIC, STATISTICS, alarm_series, applies
from monitor.tracking import TrackingScale, TrackingUnion
from twin.constants import CAMERA_NAMES

MONITOR_VIEWS = (*CAMERA_NAMES, JOINT_VIEW)
"""The views a threshold is calibrated for: each camera and both together."""


RECALIBRATE = "delete it to calibrate again (`twin calibrate`; `twin run` does it on first use)"


def thresholds_from(
    calibration: list[Rollout],
    alpha: float,
    kind: str = "episode",
    statistic: str = DEFAULT_STATISTIC,
) -> dict[str, dict[str, float]]:
    """`{scorer: {view: threshold}}` of a threshold `kind` for the alarm `statistic`
    (`monitor.statistics`) for every view of `MONITOR_VIEWS` it applies to (the rollouts need
    their normalised scores: `Rollout.normalise`)."""
    return {
        s: {
            v: conformal_threshold([r.peak(s, v, kind, statistic) for r in calibration], alpha)
            for v in MONITOR_VIEWS
            if applies(statistic, kind, v)
        }
        for s in SCORERS
    }


def calibrated(record: dict, statistic: str, kind: str) -> dict[str, dict[str, float]]:  # type: ignore[type-arg]
    """`{scorer: {view: threshold}}` of a thresholds file's `record` for the alarm `statistic`
    under a `kind` threshold: `thresholds` holds the paper's rule (`score`), `statistics` the
    others."""
    if statistic == DEFAULT_STATISTIC:
        return record["thresholds"][kind]
    return record["statistics"][statistic][kind]


def other_statistics() -> list[str]:
    """The alarm statistics a thresholds file keeps under `statistics`: all but the paper's rule,
    which `thresholds` holds."""
    return [name for name in STATISTICS.names() if name != DEFAULT_STATISTIC]


def normalisations_json(norms: dict[str, dict[str, Normalisation]]) -> dict:  # type: ignore[type-arg]
    return {k: {s: n.to_json() for s, n in by.items()} for k, by in norms.items()}


def stale_thresholds(path: Path, driver: str, monitor_dir: Path) -> str | None:
    """Why the thresholds at `path` do not hold for the driver of key `driver`
    (`lab.driving.Driving.key`) and the monitor weights now in its folder, or None when they do: a
    policy or monitor retrained after the calibration makes its thresholds meaningless."""
    if not path.exists():
        return "none calibrated yet"
    stored = read_json(path, RECALIBRATE)
    calibrated = stored.get("rollouts")
    if calibrated is None:
        return f"{path} does not say which rollouts it was calibrated on"
    current = rollout_key(driver, monitor_dir)
    if calibrated != current:
        return f"{path} was calibrated on rollouts {calibrated}, the weights now give {current}"
    if not (monitor_dir / PROGRESS_FILE).exists():
        return f"{monitor_dir} has no progress model ({PROGRESS_FILE})"
    if set(stored.get("normalisations", {})) != set(THRESHOLD_KINDS):
        return f"{path} has no {' and '.join(THRESHOLD_KINDS)} thresholds (calibrated before them)"
    others = other_statistics()
    if set(stored.get("statistics", {})) != set(others):
        return f"{path} has no {', '.join(others)} thresholds (calibrated before them)"
    if "union" not in stored.get("tracking", {}):
        return f"{path} has no thresholds beside the tracking channel (calibrated before them)"
    return None


def union_record(
    references: list[Rollout], calibration: list[Rollout], alpha: float
) -> dict[str, object]:
    """The tracking channel's record: its joints' `scale` (`TrackingScale`, fitted on the
    `references`) and `union[statistic][kind][scorer][view]`, the thresholds `[views,
    tracking]` of the views' alarm statistic beside the tracking score
    (`monitor.tracking.TrackingUnion`; every rollout normalised: `Rollout.normalise`)."""
    scale = TrackingScale.fit([r.tracking_errors() for r in references])
    arm = {id(r): scale.score(r.tracking_errors()) for r in [*references, *calibration]}

    def pairs(
        rollouts: list[Rollout], s: str, v: str, kind: str, name: str
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(alarm_series(name, r.view_scores(s, v, kind)), arm[id(r)]) for r in rollouts]

    union = {
        name: {
            kind: {
                s: {
                    v: list(
                        TrackingUnion.fit(pairs(references, s, v, kind, name)).thresholds(
                            pairs(calibration, s, v, kind, name), alpha
                        )
                    )
                    for v in MONITOR_VIEWS
                    if applies(name, kind, v)
                }
                for s in SCORERS
            }
            for kind in THRESHOLD_KINDS
        }
        for name in STATISTICS.names()
    }
    return {"scale": list(scale.values), "union": union}


def calibrate_run(
    setup: StudySetup, episodes: int, alpha: float = ALPHA, reference: int = REFERENCE_EPISODES
) -> Path:
    """Thresholds of every kind from `episodes` successful rollouts, normalised as fitted on
    `reference` other successes (`StudySetup.normalisations`), and the arm's tracking channel
    (`union_record`: its scale fitted on the same reference successes), stored beside the
    monitor."""
    setup.reference = reference
    calibration, _ = setup.successes(CALIBRATION_SEEDS, episodes)
    references = setup.normalised_references()
    out = thresholds_path(setup.monitor_dir, setup.driving.label)
    record = {
        "alpha": alpha,
        "episodes": episodes,
        "reference": {"episodes": reference, "first_seed": REFERENCE_SEEDS},
        "encoder": setup.encoder.identity,
        "rollouts": rollout_key(setup.driving.key, setup.monitor_dir),
        "thresholds": {k: thresholds_from(calibration, alpha, k) for k in THRESHOLD_KINDS},
        "statistics": {
            name: {k: thresholds_from(calibration, alpha, k, name) for k in THRESHOLD_KINDS}
            for name in other_statistics()
        },
        "normalisations": normalisations_json(setup.normalisations()),
        "tracking": union_record(references, calibration, alpha),
    }
    write_json(out, record)
    return out
