"""The action-conditioned flow-matching world model of FoMo-FD.

For each view it learns the nominal distribution of the endpoint latent `z_{t+K}` given the latent
history `z_{t-L+1:t}` and the action chunk `a_{t:t+K-1}`, by flow matching on the linear path
(`x_0 ~ N(0, sigma^2 I)` at tau = 0, data at tau = 1, target velocity `x_1 - x_0`).

Per view, a branch patchifies each latent frame (2x2 patches of the 16x16x8 grid -> 64 tokens),
adds temporal and spatial position embeddings and runs blocks of temporal attention (over the
history and the noisy endpoint frame; history frames do not see the endpoint), spatial attention
(over a frame's tokens), cross-attention to action tokens and an MLP, each modulated adaLN-style by
the flow time and a global action embedding. The action conditioner is shared by the views. An
auxiliary head G predicts `z_{t+1}` from the history tokens (training only).

With `history = 0` and `conditioning = "none"` the same network is a flow-matching model of a single
frame's latent: the logpZO baseline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

CONDITIONING_MODES = ("none", "mod", "tok", "tok+mod")


@dataclass(frozen=True)
class WorldModelConfig:
    """World-model settings; defaults are the paper's (L = K = 4, Tok+Mod, lambdas 1 / 0.5)."""

    latent_shape: tuple[int, int, int] = (16, 16, 8)
    history: int = 4
    """L: latent frames of history."""
    horizon: int = 4
    """K: steps from the last history frame to the predicted endpoint (= actions conditioned on)."""
    action_dim: int = 7
    views: tuple[str, ...] = ("fixed", "wrist")
    patch: int = 2
    hidden: int = 128
    depth: int = 2
    """Two blocks keep training short and WM-NC scoring within a control period on a CPU."""
    heads: int = 4
    conditioning: str = "tok+mod"
    sigma: float = 1.0
    lambda_fm: float = 1.0
    lambda_aux: float = 0.5

    def __post_init__(self) -> None:
        if self.conditioning not in CONDITIONING_MODES:
            raise ValueError(
                f"unknown conditioning {self.conditioning!r}; "
                f"valid: {', '.join(CONDITIONING_MODES)}"
            )
        h, w, _ = self.latent_shape
        if h % self.patch or w % self.patch or self.hidden % self.heads:
            raise ValueError("the latent grid must divide by patch, and hidden by heads")
        if self.history < 0 or self.horizon < 1 or self.sigma <= 0:
            raise ValueError("history must be >= 0, horizon >= 1 and sigma > 0")

    @property
    def uses_actions(self) -> bool:
        return self.conditioning != "none"

    @property
    def tokens_per_frame(self) -> int:
        h, w, _ = self.latent_shape
        return (h // self.patch) * (w // self.patch)


def timestep_embedding(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding `(B, dim)` of flow times `(B,)` in [0, 1]."""
    half = dim // 2
    steps = torch.arange(half, dtype=torch.float32, device=tau.device)
    freqs = torch.exp(-math.log(10000.0) * (steps / half))
    angles = 1000.0 * tau.float()[:, None] * freqs[None, :]
    return torch.cat([angles.cos(), angles.sin()], dim=-1)


class ActionConditioner(nn.Module):
    """Action chunk `(B, K, A)` -> action tokens `(B, K, D)` and a global embedding `(B, D)`."""

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, config: WorldModelConfig) -> None:
        super().__init__()
        d, k, a = config.hidden, config.horizon, config.action_dim
        self.token = nn.Sequential(nn.Linear(a, d), nn.GELU(), nn.Linear(d, d))
        self.position = nn.Parameter(torch.zeros(1, k, d))
        self.summary = nn.Sequential(nn.Linear(k * a, d), nn.GELU(), nn.Linear(d, d))
        self.register_buffer("mean", torch.zeros(a))
        self.register_buffer("std", torch.ones(a))

    def forward(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a = (actions.float() - self.mean) / self.std
        return self.token(a) + self.position, self.summary(a.flatten(1))


def _modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale[:, None, None]) + shift[:, None, None]


class Block(nn.Module):
    """Temporal attention, spatial attention, action cross-attention, MLP on `(B, T, N, D)`."""

    def __init__(self, d: int, heads: int, cross: bool) -> None:
        super().__init__()
        self.norms = nn.ModuleList(nn.LayerNorm(d, elementwise_affine=False) for _ in range(3))
        self.temporal = nn.MultiheadAttention(d, heads, batch_first=True)
        self.spatial = nn.MultiheadAttention(d, heads, batch_first=True)
        self.cross = nn.MultiheadAttention(d, heads, batch_first=True) if cross else None
        self.cross_norm = nn.LayerNorm(d) if cross else None
        self.mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.GELU(), nn.Linear(4 * d, d))
        self.modulation = nn.Linear(d, 9 * d)
        nn.init.zeros_(self.modulation.weight)
        nn.init.zeros_(self.modulation.bias)

    def forward(
        self,
        x: torch.Tensor,
        cond: torch.Tensor,
        action_tokens: torch.Tensor | None,
        mask: torch.Tensor | None,
    ) -> torch.Tensor:
        b, t, n, d = x.shape
        mods = self.modulation(nn.functional.silu(cond)).chunk(9, dim=-1)
        h = _modulate(self.norms[0](x), mods[0], mods[1]).permute(0, 2, 1, 3).reshape(b * n, t, d)
        h = self.temporal(h, h, h, attn_mask=mask, need_weights=False)[0]
        x = x + mods[2][:, None, None] * h.reshape(b, n, t, d).permute(0, 2, 1, 3)
        h = _modulate(self.norms[1](x), mods[3], mods[4]).reshape(b * t, n, d)
        h = self.spatial(h, h, h, need_weights=False)[0]
        x = x + mods[5][:, None, None] * h.reshape(b, t, n, d)
        if self.cross is not None and action_tokens is not None:
            assert self.cross_norm is not None
            q = self.cross_norm(x).reshape(b, t * n, d)
            x = x + self.cross(q, action_tokens, action_tokens, need_weights=False)[0].reshape(
                b, t, n, d
            )
        h = _modulate(self.norms[2](x), mods[6], mods[7])
        return x + mods[8][:, None, None] * self.mlp(h)


class ViewBranch(nn.Module):
    """One view's backbone: velocity of the endpoint frame and the auxiliary next-latent head."""

    mask: torch.Tensor
    is_noisy: torch.Tensor

    def __init__(self, config: WorldModelConfig) -> None:
        super().__init__()
        self.config = config
        h, w, z = config.latent_shape
        p, d = config.patch, config.hidden
        self.grid = (h // p, w // p)
        frames = config.history + 1
        self.embed = nn.Linear(p * p * z, d)
        self.noisy_frame = nn.Parameter(torch.zeros(1, 1, 1, d))
        self.temporal_position = nn.Parameter(torch.zeros(1, frames, 1, d))
        self.spatial_position = nn.Parameter(torch.randn(1, 1, config.tokens_per_frame, d) * 0.02)
        cross = config.conditioning in ("tok", "tok+mod")
        self.blocks = nn.ModuleList(Block(d, config.heads, cross) for _ in range(config.depth))
        self.out_norm = nn.LayerNorm(d, elementwise_affine=False)
        self.out_modulation = nn.Linear(d, 2 * d)
        self.out = nn.Linear(d, p * p * z)
        self.aux = nn.Linear(d, p * p * z) if config.history > 0 else None
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        # History frames attend to history only; the noisy endpoint frame attends to all frames.
        mask = torch.zeros(frames, frames, dtype=torch.bool)
        mask[: config.history, config.history] = True
        self.register_buffer("mask", mask)
        is_noisy = torch.zeros(1, frames, 1, 1)
        is_noisy[:, -1] = 1.0
        self.register_buffer("is_noisy", is_noisy)

    def patchify(self, z: torch.Tensor) -> torch.Tensor:
        """`(B, F, H, W, Z)` -> `(B, F, N, p*p*Z)`."""
        b, f, h, w, c = z.shape
        p = self.config.patch
        z = z.reshape(b, f, h // p, p, w // p, p, c).permute(0, 1, 2, 4, 3, 5, 6)
        return z.reshape(b, f, (h // p) * (w // p), p * p * c)

    def unpatchify(self, tokens: torch.Tensor) -> torch.Tensor:
        """`(B, N, p*p*Z)` -> `(B, H, W, Z)`."""
        b = tokens.shape[0]
        p = self.config.patch
        gh, gw = self.grid
        z = self.config.latent_shape[2]
        x = tokens.reshape(b, gh, gw, p, p, z).permute(0, 1, 3, 2, 4, 5)
        return x.reshape(b, gh * p, gw * p, z)

    def forward(
        self,
        x_tau: torch.Tensor,
        cond: torch.Tensor,
        history: torch.Tensor,
        action_tokens: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        frames = torch.cat([history, x_tau[:, None]], dim=1)  # (B, L+1, H, W, Z)
        x = self.embed(self.patchify(frames)) + self.temporal_position + self.spatial_position
        x = x + self.noisy_frame * self.is_noisy
        for block in self.blocks:
            x = block(x, cond, action_tokens, self.mask)
        shift, scale = self.out_modulation(nn.functional.silu(cond)).chunk(2, dim=-1)
        endpoint = self.out_norm(x[:, -1]) * (1 + scale[:, None]) + shift[:, None]
        velocity = self.unpatchify(self.out(endpoint))
        aux = self.unpatchify(self.aux(x[:, -2])) if self.aux is not None else None
        return velocity, aux


class FlowWorldModel(nn.Module):
    """View-specific branches and a shared action conditioner; `velocity(view, x, tau, ctx)`."""

    def __init__(self, config: WorldModelConfig) -> None:
        super().__init__()
        self.config = config
        self.branches = nn.ModuleDict({view: ViewBranch(config) for view in config.views})
        self.actions = ActionConditioner(config) if config.uses_actions else None
        d = config.hidden
        self.time = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))

    def _condition(
        self, tau: torch.Tensor, actions: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        cond = self.time(timestep_embedding(tau, self.config.hidden))
        tokens = None
        if self.actions is not None and actions is not None:
            tokens, summary = self.actions(actions)
            if self.config.conditioning in ("mod", "tok+mod"):
                cond = cond + summary
            if self.config.conditioning == "mod":
                tokens = None
        return cond, tokens

    def forward(
        self,
        view: str,
        x_tau: torch.Tensor,
        tau: torch.Tensor,
        history: torch.Tensor,
        actions: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Velocity `(B, H, W, Z)` at `x_tau` and the auxiliary `z_{t+1}` (None without history).

        `tau`: `(B,)`; `history`: `(B, L, H, W, Z)`; `actions`: `(B, K, A)` or None.
        """
        cond, tokens = self._condition(tau, actions)
        return self.branches[view](x_tau, cond, history, tokens)

    def loss(
        self,
        view: str,
        history: torch.Tensor,
        actions: torch.Tensor | None,
        endpoint: torch.Tensor,
        next_latent: torch.Tensor | None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """`lambda_FM * L_FM + lambda_aux * L_aux` for a batch of windows of one view."""
        c = self.config
        x0 = torch.randn_like(endpoint) * c.sigma
        tau = torch.rand(endpoint.shape[0], device=endpoint.device)
        t = tau[:, None, None, None]
        x_tau = (1 - t) * x0 + t * endpoint
        velocity, aux = self(view, x_tau, tau, history, actions)
        fm = (velocity - (endpoint - x0)).pow(2).mean()
        total = c.lambda_fm * fm
        parts = {"fm": fm.item()}
        if aux is not None and next_latent is not None:
            aux_loss = (aux - next_latent).pow(2).mean()
            total = total + c.lambda_aux * aux_loss
            parts["aux"] = aux_loss.item()
        return total, parts
