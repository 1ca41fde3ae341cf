"""What decides a `twin run` (`RunConfig`, saved as `config.json` so it can be replayed) and the
loaded parts it runs with (`RunParts`), built on first use (`lab.train.build`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from lab.defaults import (
    CALIBRATION_EPISODES,
    DEMONSTRATIONS,
    PAPER_LATENCY,
    RETRACT_DISTANCE,
    THRESHOLD,
)
from lab.episode import DRIVERS, Driver, make_driver
from monitor.calibration import JOINT_VIEW
from monitor.normalise import THRESHOLD_KINDS
from monitor.online import OnlineMonitor
from monitor.scoring import SCORERS, SolverConfig
from twin.constants import CONTROL_PERIOD
from twin.encoder import Encoder, default_encoder

VIEW_CHOICES = ("wrist", "fixed", JOINT_VIEW)
"""The alarm views: one camera (the paper's wrist view by default), or both together
(`monitor.normalise`)."""


@dataclass(frozen=True)
class RunConfig:
    """Everything that decides a run; saved as `config.json` so it can be replayed."""

    scenario: str
    intervene: str = "pause"
    seed: int = 0
    policy: str = "act"
    """Who drives: `act` (the DINOv2-ACT policy) or `expert` (the scripted expert)."""
    view: str = "wrist"
    scorer: str = "wm-nc"
    threshold: str = THRESHOLD
    """The threshold kind (`monitor.normalise.THRESHOLD_KINDS`): `episode` (the paper's) or
    `progress` (the score divided by its nominal scale at the step's progress)."""
    operator: str = "scripted_expert"
    retract_distance: float = RETRACT_DISTANCE
    latency: float | str = PAPER_LATENCY
    """Seconds from an observation to the monitor's verdict on it, in simulated time (0: at
    once; the default is the paper's 1/13.98 s), or `measured`: encode + latents + score as
    timed in this run."""
    latency_budget: float | None = CONTROL_PERIOD
    """Seconds the monitor's verdict may take before the watchdog raises the alarm (None: no
    latency check)."""
    encoder: str = ""
    """The encoder's registered name (empty: the device's `twin.encoder.default_encoder`)."""
    encoder_weights: str | None = None
    device: str = "cpu"
    """Where the encoder, the policy and the monitor compute (`twin.device`: `cpu`, `cuda:0`)."""

    def __post_init__(self) -> None:
        if not self.encoder:
            object.__setattr__(self, "encoder", default_encoder(torch.device(self.device)))
        if self.view not in VIEW_CHOICES:
            raise ValueError(f"unknown view {self.view!r}; valid: {', '.join(VIEW_CHOICES)}")
        if self.threshold not in THRESHOLD_KINDS:
            valid = ", ".join(THRESHOLD_KINDS)
            raise ValueError(f"unknown threshold {self.threshold!r}; valid: {valid}")
        SCORERS.get(self.scorer)
        measured = self.latency == "measured"
        if not measured and not (isinstance(self.latency, float | int) and self.latency >= 0):
            raise ValueError(f"latency must be seconds >= 0 or 'measured', not {self.latency!r}")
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
