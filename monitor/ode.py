"""Fixed-step ODE solvers for flow transport: `integrate(field, x, start, end, steps, method)`.

`field(x, tau)` is a velocity `dx/dtau`; integrating from `start` to `end` with `end < start`
runs the flow backward (inverse transport). Each method is an explicit Runge-Kutta scheme.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from registry import Registry

Field = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def _euler(field: Field, x: torch.Tensor, tau: torch.Tensor, h: float) -> torch.Tensor:
    return x + h * field(x, tau)


def _midpoint(field: Field, x: torch.Tensor, tau: torch.Tensor, h: float) -> torch.Tensor:
    return x + h * field(x + 0.5 * h * field(x, tau), tau + 0.5 * h)


def _rk4(field: Field, x: torch.Tensor, tau: torch.Tensor, h: float) -> torch.Tensor:
    k1 = field(x, tau)
    k2 = field(x + 0.5 * h * k1, tau + 0.5 * h)
    k3 = field(x + 0.5 * h * k2, tau + 0.5 * h)
    k4 = field(x + h * k3, tau + h)
    return x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


SOLVERS: Registry[Callable[[Field, torch.Tensor, torch.Tensor, float], torch.Tensor]] = Registry(
    "ODE solver"
)
SOLVERS.add("euler", _euler)
SOLVERS.add("midpoint", _midpoint)
SOLVERS.add("rk4", _rk4)


def integrate(
    field: Field, x: torch.Tensor, start: float, end: float, steps: int, method: str = "euler"
) -> torch.Tensor:
    """Integrate `dx/dtau = field(x, tau)` from `tau = start` to `end` in `steps` equal steps.
    `x` is `(B, ...)`; `field` gets `tau` as a `(B,)` tensor."""
    step = SOLVERS.get(method)
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    h = (end - start) / steps
    for i in range(steps):
        tau = torch.full((x.shape[0],), start + i * h, dtype=x.dtype, device=x.device)
        x = step(field, x, tau, h)
    return x
