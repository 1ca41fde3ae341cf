"""What decides a `twin run` (`RunConfig`, saved as `config.json` so it can be replayed) and the
loaded parts it runs with (`RunParts`), built on first use (`lab.train.build`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from lab.defaults import CALIBRATION_EPISODES, DEMONSTRATIONS
from lab.driving import DRIVERS, Driving
from lab.episode import Driver
from lab.settings import EncoderSettings, SupervisionSettings
from monitor.online import OnlineMonitor
from monitor.scoring import SolverConfig
from monitor.tracking import TrackingChannel, TrackingScale
from twin.encoder import Encoder, default_encoder


@dataclass(frozen=True)
class RunConfig(SupervisionSettings, EncoderSettings):
    """Everything that decides a run (with the shared settings: `lab.settings`); saved as
    `config.json` so it can be replayed."""

    scenario: str
    seed: int = 0
    policy: str = "act"
    """Who drives (`lab.driving.DRIVERS`): `act` (the DINOv2-ACT policy), `expert` (the scripted
    expert) or `lerobot` (the lerobot policy folder `policy_dir`)."""
    policy_dir: str | None = None
    """The policy folder (None: the task's DINOv2-ACT folder for `act`, built on first use)."""
    operator: str = "scripted_expert"
    """Who takes over after a hand-off (`intervene.handoff.OPERATORS`)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.encoder:
            object.__setattr__(self, "encoder", default_encoder(torch.device(self.device)))
        DRIVERS.get(self.policy)


@dataclass
class RunParts:
    """The loaded encoder, who drives (`driving`) and its driver (the driving's, or one that
    wraps it), monitor (the run's scorer, normalised for the run's threshold kind) and thresholds
    `{scorer: {view: threshold}}` of that kind and alarm statistic, and where they came from."""

    encoder: Encoder
    driver: Driver
    monitor: OnlineMonitor
    thresholds: dict[str, dict[str, float]]
    artifacts: dict[str, str]
    driving: Driving
    tracking: TrackingChannel | None = None
    """The arm's tracking channel (`monitor.tracking`), with `tracking` on (the views' thresholds
    then those calibrated beside it: `monitor.tracking.TrackingUnion`)."""


def build_parts(config: RunConfig, demonstrations: int = DEMONSTRATIONS) -> RunParts:
    """Load the run's encoder, policy, monitor and thresholds, building what is missing first
    (`lab.train.build`)."""
    from lab.rollouts.calibration import RECALIBRATE, calibrated
    from lab.rollouts.progress import load_progress
    from lab.rollouts.setup import check_current
    from lab.stored import read_json
    from lab.train.build import build_missing
    from monitor.artifacts import load_models
    from monitor.normalise import Normalisation
    from scenarios import resolve

    task = resolve(config.scenario).task
    encoder = Encoder(config.encoder, weights=config.encoder_weights, device=config.device)
    folder = Path(config.policy_dir) if config.policy_dir else None
    driving, monitor_dir, path = build_missing(
        task, encoder, config.policy, demonstrations, CALIBRATION_EPISODES, folder
    )
    models = load_models(monitor_dir, encoder.identity, encoder.device)
    check_current(driving, monitor_dir)
    calibration = read_json(path, RECALIBRATE, ("thresholds", "normalisations"))
    norm = Normalisation.from_json(calibration["normalisations"][config.threshold][config.scorer])
    progress, _ = load_progress(monitor_dir)
    thresholds = calibrated(calibration, config.statistic, config.threshold)
    tracking = None
    if config.tracking == "on":  # the views' thresholds calibrated beside the tracking channel's
        record = calibration["tracking"]
        union = record["union"][config.statistic][config.threshold][config.scorer]
        thresholds = {**thresholds, config.scorer: {v: views for v, (views, _) in union.items()}}
        tracking = TrackingChannel(TrackingScale(tuple(record["scale"])), union[config.view][1])
    monitor = OnlineMonitor(
        models,
        [config.scorer],
        {config.scorer: thresholds[config.scorer]},
        solver=SolverConfig(),
        normalisations={config.scorer: norm},
        progress=progress,
        statistic=config.statistic,
    )
    artifacts = {
        "policy": driving.describe(),
        "driver": driving.key,
        "monitor": str(monitor_dir),
        "thresholds": str(path),
    }
    return RunParts(encoder, driving.driver, monitor, thresholds, artifacts, driving, tracking)
