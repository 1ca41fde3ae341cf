"""The feature-space beta-VAE of FoMo-FD (one per view).

It compresses the channels of the encoder's patch features and keeps the grid: `(B, 16, 16, 384)`
-> latents `(B, 16, 16, 8)`. Features are first normalised per channel with statistics of the
training demonstrations. The loss is

    L = ||R(z) - y||^2 + beta * KL(N(mu, sigma) || N(0, I)) + gamma * L_util,

with `L_util` the KL divergence of the normalised per-channel variance of the encoder mean from
the uniform distribution over channels (zero when every latent channel carries the same variance;
it discourages information from collapsing into a few channels). After training the VAE is frozen
and the posterior mean, re-standardised per channel, is the latent.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class VAEConfig:
    """Sizes and weights of the feature VAE (the paper's values as defaults)."""

    feature_dim: int = 384
    latent_dim: int = 8
    hidden_dim: int = 256
    beta: float = 0.01
    gamma: float = 0.5

    def __post_init__(self) -> None:
        if min(self.feature_dim, self.latent_dim, self.hidden_dim) < 1 or self.beta < 0:
            raise ValueError("VAE dimensions must be >= 1 and beta >= 0")


def utilisation_loss(mu: torch.Tensor) -> torch.Tensor:
    """KL(p || uniform) of p_c = Var(mu_c) / sum_c Var(mu_c); `mu` is `(..., C)`."""
    variance = mu.reshape(-1, mu.shape[-1]).var(dim=0) + 1e-8
    p = variance / variance.sum()
    return (p * torch.log(p * p.numel())).sum()


class FeatureVAE(nn.Module):
    """Per-patch encoder/decoder (1x1 convolutions plus one 3x3 for local context)."""

    feature_mean: torch.Tensor
    feature_std: torch.Tensor
    latent_mean: torch.Tensor
    latent_std: torch.Tensor

    def __init__(self, config: VAEConfig) -> None:
        super().__init__()
        self.config = config
        c, h, z = config.feature_dim, config.hidden_dim, config.latent_dim
        self.encoder = nn.Sequential(
            nn.Conv2d(c, h, 1),
            nn.GELU(),
            nn.Conv2d(h, h, 3, padding=1),
            nn.GELU(),
            nn.Conv2d(h, 2 * z, 1),
        )
        self.decoder = nn.Sequential(
            nn.Conv2d(z, h, 1), nn.GELU(), nn.Conv2d(h, h, 1), nn.GELU(), nn.Conv2d(h, c, 1)
        )
        self.register_buffer("feature_mean", torch.zeros(c))
        self.register_buffer("feature_std", torch.ones(c))
        self.register_buffer("latent_mean", torch.zeros(z))
        self.register_buffer("latent_std", torch.ones(z))

    def set_feature_stats(self, features: torch.Tensor) -> None:
        """Per-channel mean/std of training features `(N, H, W, C)`."""
        flat = features.reshape(-1, features.shape[-1]).float()
        self.feature_mean.copy_(flat.mean(0))
        self.feature_std.copy_(flat.std(0).clamp_min(1e-6))

    def normalise(self, features: torch.Tensor) -> torch.Tensor:
        return (features.float() - self.feature_mean) / self.feature_std

    def encode(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Features `(B, H, W, C)` -> posterior mean and log-variance `(B, H, W, Z)`."""
        x = self.normalise(features).permute(0, 3, 1, 2)
        mu, logvar = self.encoder(x).permute(0, 2, 3, 1).chunk(2, dim=-1)
        return mu, logvar.clamp(-10.0, 10.0)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Latents `(B, H, W, Z)` -> normalised features `(B, H, W, C)`."""
        return self.decoder(z.permute(0, 3, 1, 2)).permute(0, 2, 3, 1)

    def loss(self, features: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        mu, logvar = self.encode(features)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        recon = (self.decode(z) - self.normalise(features)).pow(2).sum(-1).mean()
        kl = (0.5 * (mu.pow(2) + logvar.exp() - 1.0 - logvar)).sum(-1).mean()
        util = utilisation_loss(mu)
        total = recon + self.config.beta * kl + self.config.gamma * util
        parts = {"recon": recon.item(), "kl": kl.item(), "util": util.item()}
        return total, parts

    def set_latent_stats(self, mu: torch.Tensor) -> None:
        """Per-channel mean/std of the posterior means of the training features."""
        flat = mu.reshape(-1, mu.shape[-1])
        self.latent_mean.copy_(flat.mean(0))
        self.latent_std.copy_(flat.std(0).clamp_min(1e-6))

    @torch.no_grad()
    def latents(self, features: torch.Tensor) -> torch.Tensor:
        """The frozen latent: posterior mean, standardised per channel, `(B, H, W, Z)`."""
        mu, _ = self.encode(features)
        return (mu - self.latent_mean) / self.latent_std
