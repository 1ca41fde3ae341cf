"""`twin train monitor`: the FoMo-FD monitor (per-view VAEs, the flow-matching world model) and the
baselines logpZO and RND, trained on a task's demonstrations: on what the arm was sent at every
frame (`lab.data.datasets.executed_actions`), so a recording with executed-action noise (the
policy's, DART) serves as well as a clean one."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np

from lab.data.datasets import ensure_demos, executed_actions, open_dataset
from lab.data.features import encode_dataset
from lab.data.recording import (
    recorded_action_noise,
    recorded_twin,
    recording_meta,
)
from lab.paths import monitor_demos, monitor_dir
from lab.train.curves import LOG, write_curves
from lab.train.resume import RESUME, ResumeFile
from monitor.artifacts import CONFIG, save_models
from monitor.rnd import RNDConfig
from monitor.scoring import MonitorModels
from monitor.train import MonitorData, MonitorTrainConfig, train_monitor
from monitor.vae import VAEConfig
from monitor.world_model import WorldModelConfig
from twin.encoder import Encoder


def train_monitor_models(
    data: MonitorData,
    encoder: Encoder,
    wm: WorldModelConfig,
    train: MonitorTrainConfig,
    log: Path | None = None,
    on_step: Callable[[], None] | None = None,
    resume: ResumeFile | None = None,
) -> tuple[MonitorModels, dict[str, list[float]]]:
    """`monitor.train.train_monitor` with the sizes `twin train monitor` gives `encoder`'s
    features (the VAE on its feature width, RND on the world model's latent shape), on the
    encoder's device."""
    return train_monitor(
        data,
        encoder.identity,
        VAEConfig(feature_dim=encoder.dim),
        wm,
        RNDConfig(latent_shape=wm.latent_shape),
        train,
        log,
        on_step,
        encoder.device,
        resume,
    )


def train_monitor_run(
    task: str,
    *,
    demos: Path | None,
    episodes: int,
    out: Path | None,
    encoder: Encoder,
    train: MonitorTrainConfig,
    wm: WorldModelConfig | None = None,
    on_step: Callable[[], None] | None = None,
) -> Path:
    """Train the VAEs, the world model, logpZO and RND on the task's demonstrations (`demos`,
    None: `lab.paths.monitor_demos`, recorded when missing; `on_step()` before every training
    step); returns the monitor folder."""
    demos = demos or monitor_demos(task)
    ensure_demos(task, demos, episodes)
    recorded = recording_meta(demos)
    dataset = open_dataset(demos)
    actions, frame_episodes = executed_actions(dataset)  # before encoding: refused at once
    cache = encode_dataset(dataset, encoder)
    data = MonitorData(features=dict(cache.views), actions=actions, episodes=frame_episodes)
    wm = wm or WorldModelConfig()
    out = out or monitor_dir(task, encoder.identity)
    out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    log = out / LOG
    (out / CONFIG).unlink(missing_ok=True)  # an interrupted training never looks finished
    trained_on = {
        "task": task,
        "demonstrations": str(demos),
        "action_noise": recorded_action_noise(recorded),
        **recorded_twin(recorded),
        "frames": len(data.actions),
        "train": asdict(train),
    }
    key = {**trained_on, "encoder": encoder.identity, "world_model": asdict(wm)}
    resume = ResumeFile(out / RESUME, key)
    if not resume.resuming:
        log.unlink(missing_ok=True)
    models, curves = train_monitor_models(data, encoder, wm, train, log, on_step, resume)
    meta = {
        **trained_on,
        "training_seconds": round(time.time() - start + resume.earlier, 1),
        "device": str(encoder.device),
        "final_losses": {k: float(np.mean(v[-50:])) for k, v in curves.items()},
        "encoder_pretrained": encoder.pretrained,
    }
    save_models(out, models, meta)
    resume.finish()
    write_curves(out)
    return out
