"""Models of the default sizes with fresh weights, for the benchmarks that time them where no
build exists (speed does not depend on the weights)."""

from __future__ import annotations

import numpy as np

from lab.train.monitor import train_monitor_models
from monitor.scoring import MonitorModels
from monitor.train import MonitorData, MonitorTrainConfig
from monitor.world_model import WorldModelConfig
from policy.dino_act import LoadedPolicy, PolicyEnsemble, PolicySize, new_policy
from twin.constants import CAMERA_NAMES, OBS_STATE
from twin.encoder import Encoder


def fresh_policy(encoder: Encoder) -> PolicyEnsemble:
    """A DINOv2-ACT policy of the default size with fresh weights and unit statistics."""
    stats = {
        k: {"mean": np.zeros(7), "std": np.ones(7), "min": -np.ones(7), "max": np.ones(7)}
        for k in (OBS_STATE, "action")
    }
    policy, pre, post = new_policy(
        encoder.dim, encoder.grid, PolicySize(), stats, str(encoder.device)
    )
    return PolicyEnsemble([LoadedPolicy(policy.eval(), pre, post, {})])


def fresh_models(encoder: Encoder) -> MonitorModels:
    """The monitor's four models at their default sizes with fresh weights (no training step),
    on the encoder's device."""
    rng = np.random.default_rng(0)
    features = {
        v: rng.standard_normal((32, *encoder.grid, encoder.dim)).astype(np.float32)
        for v in CAMERA_NAMES
    }
    data = MonitorData(features, np.zeros((32, 7), np.float32), np.zeros(32, np.int64))
    untrained = MonitorTrainConfig(vae_steps=0, world_model_steps=0, logpzo_steps=0, rnd_steps=0)
    models, _ = train_monitor_models(data, encoder, WorldModelConfig(), untrained)
    return models
