"""Nonconformity scorers over windows of latents and actions, and the models they use.

A window ending at step t holds the history `z_{t-K-L+1 : t-K}` `(B, L, H, W, Z)`, the actions
`a_{t-K : t-1}` `(B, K, A)` and the endpoint `z_t` `(B, H, W, Z)`. Every scorer returns `(B,)`:

- `wm-nc`: integrate the world model's ODE backward from `x_1 = z_t` to tau = 0 and take
  `||eps_hat / sigma||^2` (FoMo-FD).
- `wm-pe`: integrate forward from the base mean (zeros) to tau = 1 and take the squared error of
  that deterministic prediction to `z_t`.
- `logpzo`: FAIL-Detect's score: one Euler step of a per-frame flow-matching model (no dynamics,
  no actions) from `z_t` towards the base, then `||x_0 / sigma||^2`.
- `rnd`: FIPER's random network distillation error on `z_t`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import torch

from monitor.ode import integrate
from monitor.rnd import RND
from monitor.vae import FeatureVAE
from monitor.world_model import FlowWorldModel
from registry import Registry


@dataclass(frozen=True)
class SolverConfig:
    """The inverse-transport solver; the default is documented with its measured agreement."""

    method: str = "euler"
    steps: int = 4


@dataclass(frozen=True)
class Window:
    history: torch.Tensor
    actions: torch.Tensor
    endpoint: torch.Tensor

    def to(self, device: torch.device) -> Window:
        return Window(self.history.to(device), self.actions.to(device), self.endpoint.to(device))


@dataclass
class MonitorModels:
    """Everything FoMo-FD and the baselines need, trained on one task's demonstrations."""

    vaes: dict[str, FeatureVAE]
    world_model: FlowWorldModel
    logpzo: FlowWorldModel
    rnd: dict[str, RND]
    encoder: str
    """Identity of the visual encoder whose features the models were trained on."""

    @property
    def views(self) -> tuple[str, ...]:
        return self.world_model.config.views

    @property
    def history(self) -> int:
        return self.world_model.config.history

    @property
    def horizon(self) -> int:
        return self.world_model.config.horizon

    @property
    def device(self) -> torch.device:
        """Where the models compute (`twin.device`)."""
        return next(self.world_model.parameters()).device

    def latents(self, view: str, features: torch.Tensor) -> torch.Tensor:
        """Encoder features `(B, 16, 16, C)` -> frozen latents `(B, 16, 16, Z)`, on the CPU."""
        return self.vaes[view].latents(features.to(self.device)).cpu()

    def to(self, device: torch.device) -> MonitorModels:
        for module in self.modules():
            module.to(device)
        return self

    def modules(self) -> tuple[torch.nn.Module, ...]:
        return (*self.vaes.values(), self.world_model, self.logpzo, *self.rnd.values())

    def eval(self) -> MonitorModels:
        for module in self.modules():
            module.eval()
        return self


class Scorer(ABC):
    """A nonconformity score over windows; larger means less like nominal execution."""

    name: ClassVar[str]

    def __init__(self, models: MonitorModels, solver: SolverConfig) -> None:
        self.models, self.solver = models, solver

    @torch.no_grad()
    def score(self, view: str, window: Window) -> torch.Tensor:
        """`(B,)` scores of a batch of windows of `view`, on the CPU (scored on the models'
        device)."""
        return self._score(view, window.to(self.models.device)).cpu()

    @abstractmethod
    def _score(self, view: str, window: Window) -> torch.Tensor:
        """`score` on windows already on the models' device."""


SCORERS: Registry[type[Scorer]] = Registry("scorer")


def register(name: str) -> Callable[[type[Scorer]], type[Scorer]]:
    """A class decorator: the scorer class under `name` (its `name` too)."""

    def add(cls: type[Scorer]) -> type[Scorer]:
        cls.name = name
        return SCORERS.add(name, cls)

    return add


def make_scorer(name: str, models: MonitorModels, solver: SolverConfig | None = None) -> Scorer:
    return SCORERS.get(name)(models, solver or SolverConfig())


def _squared_norm(x: torch.Tensor) -> torch.Tensor:
    return x.flatten(1).pow(2).sum(-1)


class _WorldModelScorer(Scorer):
    def field(
        self, view: str, window: Window
    ) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
        model = self.models.world_model
        actions = window.actions if model.config.uses_actions else None
        return lambda x, tau: model(view, x, tau, window.history, actions)[0]


@register("wm-nc")
class WMNC(_WorldModelScorer):
    def _score(self, view: str, window: Window) -> torch.Tensor:
        sigma = self.models.world_model.config.sigma
        eps = integrate(
            self.field(view, window),
            window.endpoint,
            1.0,
            0.0,
            self.solver.steps,
            self.solver.method,
        )
        return _squared_norm(eps / sigma)


@register("wm-pe")
class WMPE(_WorldModelScorer):
    def _score(self, view: str, window: Window) -> torch.Tensor:
        start = torch.zeros_like(window.endpoint)
        prediction = integrate(
            self.field(view, window), start, 0.0, 1.0, self.solver.steps, self.solver.method
        )
        return _squared_norm(prediction - window.endpoint)


@register("logpzo")
class LogpZO(Scorer):
    def _score(self, view: str, window: Window) -> torch.Tensor:
        model = self.models.logpzo
        z = window.endpoint
        empty = z.new_zeros((z.shape[0], 0, *z.shape[1:]))
        one = torch.ones(z.shape[0], device=z.device)
        x0 = z - model(view, z, one, empty, None)[0]
        return _squared_norm(x0 / model.config.sigma)


@register("rnd")
class RNDScore(Scorer):
    def _score(self, view: str, window: Window) -> torch.Tensor:
        return self.models.rnd[view].error(window.endpoint)


def windows(
    latents: torch.Tensor, actions: torch.Tensor, history: int, horizon: int, ends: torch.Tensor
) -> Window:
    """The windows of one episode ending at steps `ends` `(B,)`; `latents` `(T, H, W, Z)`,
    `actions` `(T, A)`."""
    first = ends - horizon - history + 1
    h = first[:, None] + torch.arange(history)[None, :]
    a = (ends - horizon)[:, None] + torch.arange(horizon)[None, :]
    return Window(latents[h], actions[a].float(), latents[ends])


def batch_scores(
    scorer: Scorer, view: str, latents: torch.Tensor, actions: torch.Tensor, batch: int = 32
) -> torch.Tensor:
    """Scores `(T,)` of every step of an episode; NaN where no full window exists yet."""
    history, horizon = scorer.models.history, scorer.models.horizon
    total = latents.shape[0]
    out = torch.full((total,), float("nan"))
    ends = torch.arange(history + horizon - 1, total)
    for start in range(0, len(ends), batch):
        chunk = ends[start : start + batch]
        out[chunk] = scorer.score(view, windows(latents, actions, history, horizon, chunk))
    return out
