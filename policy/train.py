"""Training DINOv2-ACT on cached encoder features of recorded demonstrations."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Protocol

import numpy as np
import torch
from torch.optim import Optimizer
from tqdm import tqdm

from policy.dino_act import DinoACTPolicy, LoadedPolicy, PolicySize, Processor, new_policy
from twin.constants import ACTION, OBS_IMAGE_FIXED, OBS_IMAGE_WRIST, OBS_STATE
from twin.encoder import native_bf16

STAGE = "policy"
"""The one stage of a policy's training, as its resume point names it."""


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings; the model size is `PolicySize`."""

    steps: int = 6000
    batch_size: int = 16
    lr: float = 1e-4
    weight_decay: float = 1e-4
    grad_clip: float = 10.0
    seed: int = 0
    state_noise: float | None = None
    """Std of Gaussian noise added to the normalised `observation.state` of every training batch
    (0: none; None: the task's default, which `lab.train.policy.train_policy_run` fills in before
    training). Noise hides from the policy how far along its path the demonstrating expert's arm
    already is, so that it must read the object's place from the views instead of continuing the
    motion its own state suggests; it helps on one task and hurts on another
    (docs/results/policy.md)."""
    bf16: bool = field(default_factory=native_bf16)
    """Forward pass under CPU bf16 autocast (weights and optimiser stay fp32). By default only
    on a CPU with native bf16 (where torch emulates it, it is slower: measured by
    `benchmarks/policy_training_speed.py`)."""

    def __post_init__(self) -> None:
        noise = self.state_noise
        noise_ok = noise is None or (math.isfinite(noise) and noise >= 0)
        if self.steps < 1 or self.batch_size < 1 or self.lr <= 0 or not noise_ok:
            raise ValueError(
                "steps and batch_size must be >= 1, lr > 0 and state_noise >= 0 (finite)"
            )


@dataclass(frozen=True)
class Demonstrations:
    """Frames of recorded episodes: features per view `(N, 16, 16, C)`, states and actions
    `(N, 7)`, and each frame's episode index `(N,)`."""

    fixed: np.ndarray
    wrist: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    episodes: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.states)
        if not (len(self.fixed) == len(self.wrist) == len(self.actions) == len(self.episodes) == n):
            raise ValueError("features, states, actions and episode indices differ in length")

    def chunk(self, indices: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
        """Action chunks `(B, size, 7)` starting at each frame and their padding mask
        `(B, size)`: past an episode's end the last action repeats and is marked as padding."""
        offsets = indices[:, None] + np.arange(size)[None, :]
        last = np.searchsorted(self.episodes, self.episodes[indices], side="right") - 1
        pad = offsets > last[:, None]
        offsets = np.minimum(offsets, last[:, None])
        return self.actions[offsets], pad

    def batch(self, indices: np.ndarray, chunk_size: int) -> dict[str, torch.Tensor]:
        actions, pad = self.chunk(indices, chunk_size)
        order = np.sort(indices)  # memory-mapped reads are faster in order
        back = np.argsort(np.argsort(indices))
        views = {
            key: torch.from_numpy(np.asarray(array[order], dtype=np.float32)[back]).permute(
                0, 3, 1, 2
            )
            for key, array in ((OBS_IMAGE_FIXED, self.fixed), (OBS_IMAGE_WRIST, self.wrist))
        }
        return {
            **views,
            OBS_STATE: torch.from_numpy(self.states[indices].astype(np.float32)),
            ACTION: torch.from_numpy(actions.astype(np.float32)),
            "action_is_pad": torch.from_numpy(pad),
        }


def stats_of(demos: Demonstrations) -> dict[str, dict[str, np.ndarray]]:
    """Mean/std (and min/max) of the state and action, for lerobot's normaliser."""
    out = {}
    for key, values in ((OBS_STATE, demos.states), (ACTION, demos.actions)):
        out[key] = {
            "mean": values.mean(0),
            "std": np.maximum(values.std(0), 1e-6),
            "min": values.min(0),
            "max": values.max(0),
        }
    return out


class Resume(Protocol):
    """Where an interrupted training goes on from (`lab.train.resume.ResumeFile`)."""

    earlier: float
    """The seconds the training ran before this process."""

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
    ) -> None: ...


@dataclass
class TrainResult:
    policy: DinoACTPolicy
    preprocessor: Processor
    postprocessor: Processor
    losses: list[float]
    seconds: float
    step_seconds: list[float]


def run_training(
    demos: Demonstrations,
    size: PolicySize,
    config: TrainConfig,
    log_path: Path | None = None,
    on_step: Callable[[], None] | None = None,
    init: LoadedPolicy | None = None,
    device: str | torch.device = "cpu",
    resume: Resume | None = None,
) -> TrainResult:
    """Train DINOv2-ACT on `demos` on `device`: a fresh one, or (`init`, of the same `size`,
    loaded onto `device`) a trained checkpoint continued with its own normalisation statistics
    and a fresh optimiser state. Writes one JSON line per step to `log_path` and calls
    `on_step()` before every step; with `resume`, goes on from its saved steps and saves there
    as it trains."""
    if config.state_noise is None:
        raise ValueError("TrainConfig.state_noise is None: give the task's default (0: none)")
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    if init is None:
        policy, preprocessor, postprocessor = new_policy(
            demos.fixed.shape[-1], demos.fixed.shape[1:3], size, stats_of(demos), str(device)
        )
    else:
        policy, preprocessor, postprocessor = init.policy, init.preprocessor, init.postprocessor
    policy.train()
    optimizer = torch.optim.AdamW(
        policy.get_optim_params(), lr=config.lr, weight_decay=config.weight_decay
    )
    done, losses = resume.restore(STAGE, optimizer, rng, log_path) if resume else (0, [])
    step_seconds: list[float] = []
    start = time.time()
    log = log_path.open("a" if done else "w") if log_path else None
    try:
        bar = tqdm(
            range(done, config.steps),
            desc="training policy",
            total=config.steps,
            initial=done,
            unit="step",
        )
        for step in bar:
            if on_step:
                on_step()
            began = time.perf_counter()
            indices = rng.integers(0, len(demos.states), size=config.batch_size)
            batch = preprocessor(demos.batch(indices, size.chunk_size))
            if config.state_noise:
                batch[OBS_STATE] = batch[OBS_STATE] + config.state_noise * torch.randn_like(
                    batch[OBS_STATE]
                )
            autocast = torch.device(device).type
            with torch.autocast(autocast, dtype=torch.bfloat16, enabled=config.bf16):
                loss, parts = policy.forward(batch)
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), config.grad_clip)
            optimizer.step()
            losses.append(float(loss.detach()))
            step_seconds.append(time.perf_counter() - began)
            bar.set_postfix(loss=f"{losses[-1]:.3f}")
            if log:
                log.write(json.dumps({"step": step, "loss": losses[-1], **parts}) + "\n")
            if resume:
                resume.save(STAGE, optimizer, rng, losses, log)
    finally:
        if log:
            log.close()
    policy.eval()
    seconds = (resume.earlier if resume else 0.0) + time.time() - start
    return TrainResult(policy, preprocessor, postprocessor, losses, seconds, step_seconds)
