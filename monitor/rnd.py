"""Random network distillation on the per-frame latent (FIPER's RND baseline)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class RNDConfig:
    latent_shape: tuple[int, int, int] = (16, 16, 8)
    hidden: int = 512
    output: int = 128
    seed: int = 0


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.GELU())
    return nn.Sequential(*layers)


class RND(nn.Module):
    """A fixed random target MLP and a trained predictor; score = squared prediction error."""

    def __init__(self, config: RNDConfig) -> None:
        super().__init__()
        self.config = config
        n = config.latent_shape[0] * config.latent_shape[1] * config.latent_shape[2]
        with torch.random.fork_rng():
            torch.manual_seed(config.seed)
            self.target = _mlp([n, config.hidden, config.output])
        self.target.requires_grad_(False)
        self.predictor = _mlp([n, config.hidden, config.hidden, config.output])

    def error(self, z: torch.Tensor) -> torch.Tensor:
        """Latents `(B, H, W, Z)` -> squared error `(B,)`."""
        x = z.flatten(1)
        return (self.predictor(x) - self.target(x)).pow(2).sum(-1)

    def loss(self, z: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        error = self.error(z).mean()
        return error, {"rnd": error.item()}
