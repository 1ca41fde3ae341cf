"""The progress model of a monitor (`monitor.progress`, fitted on the monitor's demonstrations and
kept in its folder) and the normalisations of scores fitted on reference successes
(`monitor.normalise`): what a calibration and a study need before their thresholds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from lab.data.datasets import executed_actions, open_dataset
from lab.data.features import encode_dataset
from lab.paths import file_digest
from lab.rollouts.store import Rollout
from lab.stored import reading
from monitor.artifacts import WEIGHTS as MONITOR_WEIGHTS
from monitor.normalise import THRESHOLD_KINDS, Normalisation
from monitor.progress import ProgressModel, progress_features
from monitor.scoring import SCORERS
from monitor.vae import FeatureVAE
from twin.constants import CAMERA_NAMES
from twin.encoder import Encoder

PROGRESS_FILE = "progress.npz"


def monitor_demo_latents(
    monitor_dir: Path, encoder: Encoder, vaes: dict[str, FeatureVAE], demos: Path | None = None
) -> tuple[dict[str, torch.Tensor], torch.Tensor, np.ndarray]:
    """The demonstrations the monitor in `monitor_dir` was trained on (or those in `demos`),
    through its frozen `vaes`: latents `{view: (N, H, W, Z)}`, executed actions `(N, A)` and the
    episode of every frame `(N,)`."""
    from monitor.train import demo_latents

    if demos is None:
        demos = Path(json.loads((monitor_dir / "monitor.json").read_text())["demonstrations"])
    dataset = open_dataset(demos)
    cache = encode_dataset(dataset, encoder)
    actions, episodes = executed_actions(dataset)
    features = {v: np.asarray(x) for v, x in cache.views.items()}
    latents = demo_latents(vaes, features)
    return latents, torch.from_numpy(actions), episodes


def progress_model(
    monitor_dir: Path, encoder: Encoder, vaes: dict[str, FeatureVAE]
) -> ProgressModel:
    """The progress model of the monitor in `monitor_dir` (its frozen `vaes`), fitted on the
    demonstrations it was trained on (their latents through its frozen VAEs and their actions); kept
    in the monitor's folder as `progress.npz` with the monitor weights' digest, fitted again when
    the weights differ."""
    path = monitor_dir / PROGRESS_FILE
    digest = file_digest(monitor_dir / MONITOR_WEIGHTS)
    if path.exists():
        model, meta = load_progress(monitor_dir)
        if meta.get("monitor") == digest:
            return model
    latents, actions, episodes = monitor_demo_latents(monitor_dir, encoder, vaes)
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
