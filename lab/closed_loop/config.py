"""What decides a `twin run` (`RunConfig`, saved as `config.json` so it can be replayed) and the
loaded parts it runs with (`RunParts`), built on first use (`lab.train.build`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from lab.defaults import CALIBRATION_EPISODES, DEMONSTRATIONS
from lab.episode import DRIVERS, Driver, make_driver
from lab.settings import EncoderSettings, SupervisionSettings
from monitor.online import OnlineMonitor
from monitor.scoring import SolverConfig
from twin.encoder import Encoder, default_encoder


@dataclass(frozen=True)
class RunConfig(SupervisionSettings, EncoderSettings):
    """Everything that decides a run (with the shared settings: `lab.settings`); saved as
    `config.json` so it can be replayed."""

    scenario: str
    seed: int = 0
    policy: str = "act"
    """Who drives: `act` (the DINOv2-ACT policy) or `expert` (the scripted expert)."""
    operator: str = "scripted_expert"
    """Who takes over after a hand-off (`intervene.handoff.OPERATORS`)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.encoder:
            object.__setattr__(self, "encoder", default_encoder(torch.device(self.device)))
        DRIVERS.get(self.policy)


@dataclass
class RunParts:
    """The loaded encoder, driver, monitor (the run's scorer, normalised for the run's threshold
    kind) and thresholds `{scorer: {view: threshold}}` of that kind, and where they came from."""

    encoder: Encoder
    driver: Driver
    monitor: OnlineMonitor
    thresholds: dict[str, dict[str, float]]
    artifacts: dict[str, str]
    policy_dir: Path | None
    """The policy folder (None with the expert)."""


def build_parts(config: RunConfig, demonstrations: int = DEMONSTRATIONS) -> RunParts:
    """Load the run's encoder, policy, monitor and thresholds, building what is missing first
    (`lab.train.build`)."""
    from lab.rollouts.calibration import RECALIBRATE
    from lab.rollouts.progress import load_progress
    from lab.rollouts.setup import check_current
    from lab.stored import read_json
    from lab.train.build import build_missing
    from monitor.artifacts import load_models
    from monitor.normalise import Normalisation
    from policy.dino_act import load_policies
    from scenarios import resolve

    task = resolve(config.scenario).task
    encoder = Encoder(config.encoder, weights=config.encoder_weights, device=config.device)
    built = build_missing(task, encoder, config.policy, demonstrations, CALIBRATION_EPISODES)
    acting = config.policy == "act"
    policy = load_policies([built.policy_dir], encoder.identity, encoder.device) if acting else None
    models = load_models(built.monitor_dir, encoder.identity, encoder.device)
    check_current(policy, built.policy_dir if policy else None, built.monitor_dir)
    calibration = read_json(built.thresholds, RECALIBRATE, ("thresholds", "normalisations"))
    norm = Normalisation.from_json(calibration["normalisations"][config.threshold][config.scorer])
    progress, _ = load_progress(built.monitor_dir)
    thresholds = calibration["thresholds"][config.threshold]
    monitor = OnlineMonitor(
        models,
        [config.scorer],
        {config.scorer: thresholds[config.scorer]},
        solver=SolverConfig(),
        normalisations={config.scorer: norm},
        progress=progress,
    )
    artifacts = {
        "policy": str(built.policy_dir) if policy else "scripted expert",
        "monitor": str(built.monitor_dir),
        "thresholds": str(built.thresholds),
    }
    return RunParts(
        encoder,
        make_driver(config.policy, policy),
        monitor,
        thresholds,
        artifacts,
        built.policy_dir if policy else None,
    )
