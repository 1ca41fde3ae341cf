"""TinyRenderer's settings: seconds to render both views under today's settings
(`twin.camera.RENDER_OPTIONS`) and under cheaper candidates, and whether each candidate's images
are today's bit for bit.

    .venv/bin/python benchmarks/render_speed.py [--task ring_over_post] [--steps 60]

The scripted expert drives the task (seeds 0, 1, ...); at every step both views are rendered
under every setting, in an order that turns by one each step, so that each is timed on the same
scenes. Prints the CPU and a markdown table of medians.
"""

from __future__ import annotations

import argparse
import time
from itertools import count

import numpy as np
from machine import describe

from lab.episode import ExpertDriver, Frame, Hook, rollout
from scenarios import Scenario
from twin.bullet import pb
from twin.camera import RENDER_OPTIONS, render
from twin.constants import CAMERA_NAMES

SETTINGS: dict[str, dict[str, object]] = {
    "today": {},
    "no segmentation mask": {"flags": pb.ER_NO_SEGMENTATION_MASK},
}
"""Each candidate's changes to `RENDER_OPTIONS`."""


class Renders(Hook):
    """Renders both views of every step under every setting; seconds per setting and step, and
    the steps whose images differed from today's."""

    def __init__(self, steps: int) -> None:
        self.left = steps
        self.seconds: dict[str, list[float]] = {name: [] for name in SETTINGS}
        self.differed: dict[str, int] = dict.fromkeys(SETTINGS, 0)

    def before(self, scenario: Scenario, frame: Frame) -> None:
        if self.left <= 0:
            return
        world = scenario.world
        assert world is not None
        views = [world.camera_matrices(camera) for camera in CAMERA_NAMES]
        names = list(SETTINGS)
        turn = self.left % len(names)
        images = {}
        for name in names[turn:] + names[:turn]:
            options = {**RENDER_OPTIONS, **SETTINGS[name]}
            start = time.perf_counter()
            images[name] = [render(world.client, *matrices, options) for matrices in views]
            self.seconds[name].append(time.perf_counter() - start)
        today = images["today"]
        for name in names:
            pairs = zip(images[name], today, strict=True)
            self.differed[name] += not all(np.array_equal(a, b) for a, b in pairs)
        self.left -= 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="ring_over_post")
    parser.add_argument("--steps", type=int, default=60)
    args = parser.parse_args()
    scenario = Scenario(args.task)
    renders = Renders(args.steps)
    for seed in count():
        if renders.left <= 0:
            break
        rollout(scenario, seed, ExpertDriver(), hooks=[renders], images=False)
    scenario.close()
    print(f"{describe()}; task {args.task}, {args.steps} steps, both views per step")
    print("\n| setting | ms per step (median) | speed-up | steps whose images differed |")
    print("|---|---|---|---|")
    today = np.median(renders.seconds["today"])
    for name, seconds in renders.seconds.items():
        median = np.median(seconds)
        print(f"| {name} | {median * 1e3:.1f} | {today / median:.2f}x | {renders.differed[name]} |")


if __name__ == "__main__":
    main()
