"""Executed-action noise for demonstrations (DART, Laskey et al. 2017).

While the expert is recorded, the arm executes the expert's joint target moved so that the tool
tip is off by a slowly varying random offset, and the recording keeps the expert's own target as
the label. The demonstrations then hold states the expert itself never visits (the tool a few mm
off its path, seen so in both views) labelled with the way back, which a policy in closed loop
needs when its own errors take it there. The offset is an Ornstein-Uhlenbeck process per world
axis, starting at zero.

Such a recording's actions are not what the arm executed, so a recording keeps what the arm was
sent beside them, which a world model learns the arm's dynamics from (`EpisodeNoise.executed`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenarios.expert import IK_ITERATIONS
from twin.arm import PSM
from twin.constants import CONTROL_PERIOD
from twin.kinematics import IKError

NOISE_STREAM = 0xDA27
"""Mixed into the episode seed, so the noise never shares draws with the scene's randomisation."""


@dataclass(frozen=True)
class ActionNoise:
    """Tool-tip offset of stationary std `std` metres per world axis, correlated over
    `time_constant` seconds."""

    std: float
    time_constant: float = 1.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.std) and self.std >= 0.0):
            raise ValueError(f"action noise std must be a finite value >= 0, not {self.std}")
        if not self.time_constant > 0.0:
            raise ValueError(f"time constant must be > 0, not {self.time_constant}")

    def episode(self, seed: int) -> EpisodeNoise:
        """The noise of the episode of `seed` (the same seed gives the same offsets)."""
        return EpisodeNoise(self, np.random.default_rng([seed, NOISE_STREAM]))


class EpisodeNoise:
    """One episode's offset process; `executed(psm, action)` gives the 7-D target to execute."""

    def __init__(self, noise: ActionNoise, rng: np.random.Generator) -> None:
        self.noise, self.rng = noise, rng
        self.rho = float(np.exp(-CONTROL_PERIOD / noise.time_constant))
        self.offset = np.zeros(3)

    def advance(self) -> np.ndarray:
        """The offset `(3,)` (m, world frame) one control step later."""
        innovation = self.rng.normal(0.0, self.noise.std, size=3)
        self.offset = self.rho * self.offset + np.sqrt(1.0 - self.rho**2) * innovation
        return self.offset

    def executed(self, psm: PSM, action: np.ndarray) -> np.ndarray:
        """`action` `(7,)` with its 6 joints moved so that the tool tip is the next `offset` away
        (world frame); the jaw unchanged. Where the moved pose has no inverse kinematics,
        `action` itself."""
        self.advance()
        if self.noise.std == 0.0:
            return action
        q = np.asarray(action[:6], dtype=float)
        target = psm.world_from_rcm @ psm.kinematics.fk(q)
        target[:3, 3] += self.offset
        try:
            moved = psm.kinematics.ik(
                np.linalg.solve(psm.world_from_rcm, target), q, max_iters=IK_ITERATIONS
            )
        except IKError:
            return action
        return np.append(moved, action[6]).astype(action.dtype)
