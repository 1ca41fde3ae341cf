"""Training FoMo-FD and its baselines on the features of expert demonstrations:
the per-view VAEs, then the world model, then logpZO and RND (on the frozen latents)."""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Protocol

import numpy as np
import torch
from torch.optim import Optimizer
from tqdm import tqdm

from monitor.rnd import RND, RNDConfig
from monitor.scoring import MonitorModels
from monitor.vae import FeatureVAE, VAEConfig
from monitor.world_model import FlowWorldModel, WorldModelConfig


@dataclass(frozen=True)
class MonitorTrainConfig:
    """Steps, batch sizes and learning rates of the four stages (sized for a 2-core CPU; the
    build's durations: docs/results/build.md)."""

    vae_steps: int = 800
    world_model_steps: int = 1500
    logpzo_steps: int = 800
    rnd_steps: int = 800
    batch_size: int = 16
    lr: float = 3e-4
    seed: int = 0


@dataclass(frozen=True)
class MonitorData:
    """Demonstration frames: features per view `(N, 16, 16, C)`, actions `(N, A)`, episode
    index `(N,)` (frames of an episode are contiguous and in order)."""

    features: dict[str, np.ndarray]
    actions: np.ndarray
    episodes: np.ndarray


class Resume(Protocol):
    """Where an interrupted training goes on from, stage by stage (`lab.train.resume`)."""

    def restore(
        self, stage: str, optimizer: Optimizer, rng: np.random.Generator, log: Path | None
    ) -> tuple[int, list[float]]: ...

    def save(
        self,
        stage: str,
        optimizer: Optimizer,
        rng: np.random.Generator,
        losses: list[float],
        log: IO[str] | None,
        force: bool = False,
    ) -> None: ...


@dataclass(frozen=True)
class Fitting:
    """What every stage's training shares: the random generator its batches are drawn from, the
    loss log, the hook called before each step and the resume point (None: none)."""

    rng: np.random.Generator
    log: Path | None = None
    on_step: Callable[[], None] | None = None
    resume: Resume | None = None


def _fit(
    name: str,
    parameters: list[torch.nn.Parameter],
    steps: int,
    lr: float,
    loss_fn: Callable[[], tuple[torch.Tensor, dict[str, float]]],
    fitting: Fitting,
) -> list[float]:
    optimizer = torch.optim.AdamW(parameters, lr=lr, weight_decay=1e-4)
    resume, rng = fitting.resume, fitting.rng
    done, losses = resume.restore(name, optimizer, rng, fitting.log) if resume else (0, [])
    handle = fitting.log.open("a") if fitting.log else None
    try:
        bar = tqdm(
            range(done, steps), desc=f"training {name}", total=steps, initial=done, unit="step"
        )
        for step in bar:
            if fitting.on_step:
                fitting.on_step()
            loss, parts = loss_fn()
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(parameters, 1.0)
            optimizer.step()
            losses.append(float(loss.detach()))
            bar.set_postfix(loss=f"{losses[-1]:.4f}")
            if handle:
                handle.write(
                    json.dumps({"stage": name, "step": step, "loss": losses[-1], **parts}) + "\n"
                )
            if resume:
                resume.save(name, optimizer, rng, losses, handle, force=step == steps - 1)
    finally:
        if handle:
            handle.close()
    return losses


def _frames(
    array: np.ndarray, indices: np.ndarray, device: torch.device | None = None
) -> torch.Tensor:
    """`array[indices]` as float32 on `device` (None: the CPU), read in index order."""
    order = np.argsort(indices)
    out = np.empty((len(indices), *array.shape[1:]), dtype=np.float32)
    out[order] = np.asarray(array[indices[order]], dtype=np.float32)
    return torch.from_numpy(out).to(device or "cpu")


def window_ends(episodes: np.ndarray, history: int, horizon: int) -> np.ndarray:
    """Indices t of frames whose window (t-L+1 .. t+K) lies within one episode."""
    index = np.arange(len(episodes))
    first = np.searchsorted(episodes, episodes, side="left")
    last = np.searchsorted(episodes, episodes, side="right") - 1
    return index[(index - history + 1 >= first) & (index + horizon <= last)]


def train_world_model(
    latents: dict[str, torch.Tensor],
    actions: torch.Tensor,
    episodes: np.ndarray,
    wm_config: WorldModelConfig,
    train: MonitorTrainConfig,
    rng: np.random.Generator,
    log: Path | None = None,
    on_step: Callable[[], None] | None = None,
    start: FlowWorldModel | None = None,
    resume: Resume | None = None,
) -> tuple[FlowWorldModel, list[float]]:
    """Flow-matching world model on frozen latents `{view: (N, H, W, Z)}` and actions `(N, A)`,
    on their device; with `start`, a copy of that model trained on (its config must be
    `wm_config`; `start` is left unchanged); with `resume`, from its saved steps."""
    if start is not None:
        if start.config != wm_config:
            raise ValueError(f"start model's config {start.config} is not {wm_config}")
        world_model = copy.deepcopy(start).train().requires_grad_(True)
    else:
        world_model = FlowWorldModel(wm_config).to(actions.device)
        if world_model.actions is not None:
            world_model.actions.mean.copy_(actions.mean(0))
            world_model.actions.std.copy_(actions.std(0).clamp_min(1e-6))
    ends = window_ends(episodes, wm_config.history, wm_config.horizon)
    if len(ends) == 0:
        raise ValueError(
            "no demonstration episode is long enough for one window (L + K + 1 frames)"
        )
    L, K = wm_config.history, wm_config.horizon

    def wm_loss() -> tuple[torch.Tensor, dict]:
        t = torch.from_numpy(rng.choice(ends, size=train.batch_size))
        hist = t[:, None] - L + 1 + torch.arange(L)[None, :]
        acts = actions[t[:, None] + torch.arange(K)[None, :]]
        total, parts = torch.zeros(()), {}
        for view in wm_config.views:
            z = latents[view]
            loss, p = world_model.loss(view, z[hist], acts, z[t + K], z[t + 1])
            total = total + loss
            parts.update({f"{view}/{k}": v for k, v in p.items()})
        return total, parts

    curve = _fit(
        "world model",
        list(world_model.parameters()),
        train.world_model_steps,
        train.lr,
        wm_loss,
        Fitting(rng, log, on_step, resume),
    )
    world_model.eval().requires_grad_(False)
    return world_model, curve


def demo_latents(
    vaes: dict[str, FeatureVAE], features: dict[str, np.ndarray]
) -> dict[str, torch.Tensor]:
    """Frozen latents of every demonstration frame, per view, on the CPU (computed on the VAEs'
    device)."""
    out = {}
    for view, vae in vaes.items():
        n, device = len(features[view]), next(vae.parameters()).device
        out[view] = torch.cat(
            [
                vae.latents(_frames(features[view], np.arange(i, min(i + 256, n)), device)).cpu()
                for i in range(0, n, 256)
            ]
        )
    return out


def train_monitor(
    data: MonitorData,
    encoder: str,
    vae_config: VAEConfig,
    wm_config: WorldModelConfig,
    rnd_config: RNDConfig,
    train: MonitorTrainConfig,
    log: Path | None = None,
    on_step: Callable[[], None] | None = None,
    device: str | torch.device = "cpu",
    resume: Resume | None = None,
) -> tuple[MonitorModels, dict[str, list[float]]]:
    """All four stages on `device`; returns the frozen models (there) and the loss curves per
    stage; `on_step()` is called before every training step. With `resume` each stage goes on
    from its saved steps (a finished one is put back as it ended) and is saved as it trains."""
    device = torch.device(device)
    torch.manual_seed(train.seed)
    rng = np.random.default_rng(train.seed)
    fitting = Fitting(rng, log, on_step, resume)
    n = len(data.actions)
    curves: dict[str, list[float]] = {}
    vaes: dict[str, FeatureVAE] = {}
    latents: dict[str, torch.Tensor] = {}
    for view in wm_config.views:
        vae = FeatureVAE(vae_config).to(device)
        sample = rng.choice(n, size=min(n, 512), replace=False)
        vae.set_feature_stats(_frames(data.features[view], sample, device))
        features = data.features[view]

        def vae_loss(
            vae: FeatureVAE = vae, features: np.ndarray = features
        ) -> tuple[torch.Tensor, dict]:
            return vae.loss(_frames(features, rng.integers(0, n, train.batch_size), device))

        curves[f"vae/{view}"] = _fit(
            f"vae/{view}", list(vae.parameters()), train.vae_steps, 1e-3, vae_loss, fitting
        )
        vae.eval().requires_grad_(False)
        with torch.no_grad():
            mus = torch.cat(
                [
                    vae.encode(_frames(features, np.arange(i, min(i + 256, n)), device))[0]
                    for i in range(0, n, 256)
                ]
            )
        vae.set_latent_stats(mus)
        latents[view] = (mus - vae.latent_mean) / vae.latent_std
        vaes[view] = vae

    actions = torch.from_numpy(np.asarray(data.actions, dtype=np.float32)).to(device)
    world_model, curves["world_model"] = train_world_model(
        latents, actions, data.episodes, wm_config, train, rng, log, on_step, resume=resume
    )

    logpzo_config = WorldModelConfig(
        latent_shape=wm_config.latent_shape,
        history=0,
        horizon=1,
        views=wm_config.views,
        patch=wm_config.patch,
        hidden=wm_config.hidden,
        depth=wm_config.depth,
        heads=wm_config.heads,
        conditioning="none",
        sigma=wm_config.sigma,
    )
    logpzo = FlowWorldModel(logpzo_config).to(device)

    def logpzo_loss() -> tuple[torch.Tensor, dict]:
        t = torch.from_numpy(rng.integers(0, n, train.batch_size))
        total, parts = torch.zeros(()), {}
        for view in wm_config.views:
            z = latents[view][t]
            loss, p = logpzo.loss(view, z.new_zeros((len(t), 0, *z.shape[1:])), None, z, None)
            total = total + loss
            parts[f"{view}/fm"] = p["fm"]
        return total, parts

    curves["logpzo"] = _fit(
        "logpzo", list(logpzo.parameters()), train.logpzo_steps, train.lr, logpzo_loss, fitting
    )

    rnds = {view: RND(rnd_config).to(device) for view in wm_config.views}

    def rnd_loss() -> tuple[torch.Tensor, dict]:
        t = torch.from_numpy(rng.integers(0, n, train.batch_size))
        total, parts = torch.zeros(()), {}
        for view, model in rnds.items():
            loss, p = model.loss(latents[view][t])
            total = total + loss
            parts[view] = p["rnd"]
        return total, parts

    params = [p for model in rnds.values() for p in model.predictor.parameters()]
    curves["rnd"] = _fit("rnd", params, train.rnd_steps, 1e-3, rnd_loss, fitting)
    models = MonitorModels(vaes, world_model, logpzo, rnds, encoder).eval()
    for module in (*vaes.values(), world_model, logpzo, *rnds.values()):
        module.requires_grad_(False)
    return models, curves
