"""`twin calibrate`: conformal thresholds from successful rollouts, and the per-view scales of the
joint score of both views, kept beside the monitor.

`thresholds_<policy>.json` records the key of the rollouts it was calibrated on, so thresholds of
weights that were retrained since are recognised as stale (`stale_thresholds`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from lab.data.datasets import demo_actions, open_dataset
from lab.data.features import encode_dataset
from lab.defaults import ALPHA, CALIBRATION_SEEDS, SCALE_DEMOS, SUCCESS_ATTEMPTS
from lab.paths import file_digest, rollout_key, thresholds_path
from lab.stored import read_json, write_json
from lab.studies.rollouts import Rollout, rollout_scores
from lab.studies.setup import StudySetup
from monitor.artifacts import WEIGHTS as MONITOR_WEIGHTS
from monitor.calibration import JOINT_VIEW, conformal_threshold
from monitor.scoring import SCORERS
from twin.constants import CAMERA_NAMES

MONITOR_VIEWS = (*CAMERA_NAMES, JOINT_VIEW)
"""The views a threshold is calibrated for: each camera and both together."""
SCALE_STATISTIC = "median episode peak"


RECALIBRATE = "delete it to calibrate again (`twin calibrate`; `twin run` does it on first use)"


def thresholds_from(calibration: list[Rollout], alpha: float) -> dict[str, dict[str, float]]:
    """`{scorer: {view: threshold}}` for every view of `MONITOR_VIEWS` (the rollouts need their
    joint scores: `Rollout.add_joint`)."""
    return {
        s: {
            v: conformal_threshold([r.peak(s, v) for r in calibration], alpha)
            for v in MONITOR_VIEWS
        }
        for s in SCORERS
    }


def monitor_demo_latents(
    setup: StudySetup, first: int | None = None
) -> tuple[dict[str, torch.Tensor], torch.Tensor, np.ndarray]:
    """The demonstrations the setup's monitor was trained on (all, or the `first` episodes),
    through its frozen VAEs: latents `{view: (N, H, W, Z)}`, actions `(N, A)` and the episode of
    every frame `(N,)`."""
    from monitor.train import demo_latents

    meta = json.loads((setup.monitor_dir / "monitor.json").read_text())
    dataset = open_dataset(Path(meta["demonstrations"]))
    cache = encode_dataset(dataset, setup.encoder)
    actions, episodes = demo_actions(dataset)
    frames = np.isin(episodes, np.unique(episodes)[:first]) if first else slice(None)
    features = {v: np.asarray(x[frames]) for v, x in cache.views.items()}
    latents = demo_latents(setup.models.vaes, features)
    return latents, torch.from_numpy(actions[frames]), episodes[frames]


def score_scales(setup: StudySetup, demos: int = SCALE_DEMOS) -> dict[str, dict[str, float]]:
    """`{scorer: {view: scale}}` for the joint score: the median over the first `demos`
    demonstrations the monitor was trained on of each one's peak score, per scorer and camera
    view (peaks, as the threshold is calibrated on peaks: scaled so, the two views' tails meet;
    the median window score instead let WM-PE's fixed view, light-bodied and heavy-tailed, decide
    alone). Fitted on the demonstrations, not on calibration rollouts, so the joint threshold's
    guarantee holds. Kept in the monitor's folder as `score_scales.json` with the monitor
    weights' digest; computed again when the weights or the statistic differ."""
    path = setup.monitor_dir / "score_scales.json"
    digest = file_digest(setup.monitor_dir / MONITOR_WEIGHTS)
    if path.exists():
        stored = read_json(path, "delete it to compute the scales again")
        wanted = {"monitor": digest, "first_demonstrations": demos, "statistic": SCALE_STATISTIC}
        if all(stored.get(k) == x for k, x in wanted.items()):
            return stored["scales"]
    latents, actions, episodes = monitor_demo_latents(setup, demos)
    chosen = np.unique(episodes)
    traces: dict[str, dict[str, list[np.ndarray]]] = {
        s: {v: [] for v in CAMERA_NAMES} for s in SCORERS
    }
    bar = tqdm(chosen, desc="scoring demonstrations for the joint view's scales", unit="episode")
    for episode in bar:
        frames = torch.from_numpy(np.flatnonzero(episodes == episode))
        episode_latents = {v: latents[v][frames].numpy() for v in CAMERA_NAMES}
        scores = rollout_scores(setup.models, episode_latents, actions[frames].numpy())
        for s in SCORERS:
            for v in CAMERA_NAMES:
                traces[s][v].append(scores[s][v])
    scales = {
        s: {
            v: float(np.median([np.nanmax(t) for t in traces[s][v] if np.isfinite(t).any()]))
            for v in CAMERA_NAMES
        }
        for s in SCORERS
    }
    record = {
        "monitor": digest,
        "first_demonstrations": demos,
        "statistic": SCALE_STATISTIC,
        "episodes_scored": len(chosen),
        "scales": scales,
    }
    write_json(path, record)
    return scales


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
    if "scales" not in stored:
        return f"{path} has no threshold for both views together (calibrated before they had one)"
    return None


def calibrate_run(setup: StudySetup, episodes: int, alpha: float = ALPHA) -> Path:
    """Thresholds from `episodes` successful rollouts, stored beside the monitor."""
    calibration, failed = setup.collect(
        "nominal", CALIBRATION_SEEDS, episodes, True, SUCCESS_ATTEMPTS * episodes
    )
    if len(calibration) < episodes:
        raise RuntimeError(
            f"only {len(calibration)} of {len(calibration) + len(failed)} rollouts succeeded; "
            f"need {episodes}"
        )
    out = thresholds_path(setup.monitor_dir, setup.policy)
    record = {
        "alpha": alpha,
        "episodes": episodes,
        "encoder": setup.encoder.identity,
        "rollouts": rollout_key(setup.policy_dir, setup.monitor_dir),
        "thresholds": thresholds_from(calibration, alpha),
        "scales": setup.scales,
    }
    write_json(out, record)
    return out
