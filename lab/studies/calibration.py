"""`twin calibrate`: conformal thresholds from successful rollouts, per threshold kind (`episode`,
`progress`), with how scores are normalised for each (fitted on reference successes, disjoint from
the calibration's: `monitor.normalise`), kept beside the monitor; and the progress model
(`monitor.progress`, fitted on the monitor's demonstrations), kept in the monitor's folder.

`thresholds_<policy>.json` records the key of the rollouts it was calibrated on, so thresholds of
weights that were retrained since are recognised as stale (`stale_thresholds`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from lab.data.datasets import demo_actions, open_dataset
from lab.data.features import encode_dataset
from lab.defaults import (
    ALPHA,
    CALIBRATION_SEEDS,
    REFERENCE_EPISODES,
    REFERENCE_SEEDS,
)
from lab.paths import file_digest, rollout_key, thresholds_path
from lab.stored import read_json, reading, write_json
from lab.studies.rollouts import Rollout
from lab.studies.setup import StudySetup
from monitor.artifacts import WEIGHTS as MONITOR_WEIGHTS
from monitor.calibration import JOINT_VIEW, conformal_threshold
from monitor.normalise import THRESHOLD_KINDS, Normalisation
from monitor.progress import ProgressModel, progress_features
from monitor.scoring import SCORERS
from twin.constants import CAMERA_NAMES

MONITOR_VIEWS = (*CAMERA_NAMES, JOINT_VIEW)
"""The views a threshold is calibrated for: each camera and both together."""
PROGRESS_FILE = "progress.npz"


RECALIBRATE = "delete it to calibrate again (`twin calibrate`; `twin run` does it on first use)"


def thresholds_from(
    calibration: list[Rollout], alpha: float, kind: str = "episode"
) -> dict[str, dict[str, float]]:
    """`{scorer: {view: threshold}}` of a threshold `kind` for every view of `MONITOR_VIEWS` (the
    rollouts need their normalised scores: `Rollout.normalise`)."""
    return {
        s: {
            v: conformal_threshold([r.peak(s, v, kind) for r in calibration], alpha)
            for v in MONITOR_VIEWS
        }
        for s in SCORERS
    }


def monitor_demo_latents(
    setup: StudySetup,
) -> tuple[dict[str, torch.Tensor], torch.Tensor, np.ndarray]:
    """The demonstrations the setup's monitor was trained on, through its frozen VAEs: latents
    `{view: (N, H, W, Z)}`, actions `(N, A)` and the episode of every frame `(N,)`."""
    from monitor.train import demo_latents

    meta = json.loads((setup.monitor_dir / "monitor.json").read_text())
    dataset = open_dataset(Path(meta["demonstrations"]))
    cache = encode_dataset(dataset, setup.encoder)
    actions, episodes = demo_actions(dataset)
    features = {v: np.asarray(x) for v, x in cache.views.items()}
    latents = demo_latents(setup.models.vaes, features)
    return latents, torch.from_numpy(actions), episodes


def progress_model(setup: StudySetup) -> ProgressModel:
    """The progress model of the setup's monitor, fitted on the demonstrations it was trained on
    (their latents through its frozen VAEs and their actions); kept in the monitor's folder as
    `progress.npz` with the monitor weights' digest, fitted again when the weights differ."""
    path = setup.monitor_dir / PROGRESS_FILE
    digest = file_digest(setup.monitor_dir / MONITOR_WEIGHTS)
    if path.exists():
        model, meta = load_progress(setup.monitor_dir)
        if meta.get("monitor") == digest:
            return model
    latents, actions, episodes = monitor_demo_latents(setup)
    features = progress_features({v: z.numpy() for v, z in latents.items()}, actions.numpy())
    model = ProgressModel.fit([features[episodes == e] for e in np.unique(episodes)])
    model.save(path, monitor=digest)
    return model


def load_progress(monitor_dir: Path) -> tuple[ProgressModel, dict[str, str]]:
    """The progress model kept in `monitor_dir` and its meta, refused in one line if damaged."""
    path = monitor_dir / PROGRESS_FILE
    with reading(path, "delete it to fit the progress model again (`twin calibrate`)"):
        return ProgressModel.load(path)


def fit_normalisations(reference: list[Rollout]) -> dict[str, dict[str, Normalisation]]:
    """`{kind: {scorer: Normalisation}}` from reference successes (their `progress` set:
    `Rollout.normalise`)."""
    return {
        kind: {
            s: Normalisation.fit(kind, [(r.scores[s], r.progress) for r in reference], CAMERA_NAMES)
            for s in SCORERS
        }
        for kind in THRESHOLD_KINDS
    }


def normalisations_json(norms: dict[str, dict[str, Normalisation]]) -> dict:  # type: ignore[type-arg]
    return {k: {s: n.to_json() for s, n in by.items()} for k, by in norms.items()}


def stale_thresholds(path: Path, policy_dir: Path | None, monitor_dir: Path) -> str | None:
    """Why the thresholds at `path` do not hold for the policy (None: the expert) and monitor
    weights now in their folders, or None when they do: a policy or monitor retrained after
    the calibration makes its thresholds meaningless."""
    if not path.exists():
        return "none calibrated yet"
    stored = read_json(path, RECALIBRATE)
    calibrated = stored.get("rollouts")
    if calibrated is None:
        return f"{path} does not say which rollouts it was calibrated on"
    current = rollout_key(policy_dir, monitor_dir)
    if calibrated != current:
        return f"{path} was calibrated on rollouts {calibrated}, the weights now give {current}"
    if not (monitor_dir / PROGRESS_FILE).exists():
        return f"{monitor_dir} has no progress model ({PROGRESS_FILE})"
    if set(stored.get("normalisations", {})) != set(THRESHOLD_KINDS):
        return f"{path} has no {' and '.join(THRESHOLD_KINDS)} thresholds (calibrated before them)"
    return None


def calibrate_run(
    setup: StudySetup, episodes: int, alpha: float = ALPHA, reference: int = REFERENCE_EPISODES
) -> Path:
    """Thresholds of every kind from `episodes` successful rollouts, normalised as fitted on
    `reference` other successes (`StudySetup.normalisations`), stored beside the monitor."""
    setup.reference = reference
    calibration, _ = setup.successes(CALIBRATION_SEEDS, episodes)
    out = thresholds_path(setup.monitor_dir, setup.policy)
    record = {
        "alpha": alpha,
        "episodes": episodes,
        "reference": {"episodes": reference, "first_seed": REFERENCE_SEEDS},
        "encoder": setup.encoder.identity,
        "rollouts": rollout_key(setup.policy_dir, setup.monitor_dir),
        "thresholds": {k: thresholds_from(calibration, alpha, k) for k in THRESHOLD_KINDS},
        "normalisations": normalisations_json(setup.normalisations()),
    }
    write_json(out, record)
    return out
