"""`twin sim`: drive the arm through seeded ruckig moves and record both cameras."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from twin.constants import CAMERA_NAMES, CONTROL_PERIOD, HOME_JOINTS
from twin.video import side_by_side, write_mp4, write_png
from twin.world import World

WAYPOINT_SPREAD = np.array([0.35, 0.30, 0.02, 1.0, 0.6, 0.6])
"""Half-range of the random waypoints around home, per joint (rad, insertion m)."""


@dataclass(frozen=True)
class SimResult:
    video: Path
    first_frame: Path
    steps: int


def random_waypoint(rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """A joint goal near home `(6,)` and a jaw angle, drawn from `rng`."""
    q = HOME_JOINTS + rng.uniform(-1.0, 1.0, size=6) * WAYPOINT_SPREAD
    return q, float(rng.uniform(0.0, 1.0))


def run_sim(seed: int, steps: int, out: Path) -> SimResult:
    """Move through random waypoints with `move_jp` for `steps` control periods; write
    `sim.mp4` (fixed | wrist) and `first_frame.png` into `out`."""
    out.mkdir(parents=True, exist_ok=True)
    frames: list[np.ndarray] = []
    with World(seed=seed) as world:
        psm = world.psm
        for _ in tqdm(range(steps), desc="twin sim", unit="step"):
            if not psm.is_busy():
                q, jaw = random_waypoint(world.rng)
                psm.move_jp(q)
                psm.jaw.move_jp(jaw)
            frames.append(side_by_side(world.render(name) for name in CAMERA_NAMES))
            world.step()
    video, first = out / "sim.mp4", out / "first_frame.png"
    write_mp4(video, frames, fps=1.0 / CONTROL_PERIOD)
    write_png(first, frames[0])
    return SimResult(video=video, first_frame=first, steps=steps)
