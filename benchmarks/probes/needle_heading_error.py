"""How well a needle-pickup policy must read the needle's heading: the scripted expert's success
when it misjudges the heading by a given angle.

    .venv/bin/python benchmarks/probes/needle_heading_error.py [--seeds 20] [--step 15]

The needle is a half circle whose heading is uniform over a full turn, so its grasp point (the
arc's middle) depends on the heading. Here the expert knows everything else (where the needle lies,
its own path) but aims at the point where the arc's middle would be were the needle turned by the
error, with the jaws across the arc's tangent there: on the wire while the error is under 90
degrees, in the empty half of the circle beyond. Errors from 0 to 180 degrees in `--step` degree
steps, each on the same `--seeds` nominal seeds (0, 1, ...; turned one way on even seeds, the other
way on odd ones). Prints a markdown table of success, grasps made and needles lifted per error, and
the success averaged over a uniform error: what a policy that cannot read the heading at all, but
does everything else as the expert does, could reach.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
from tqdm import tqdm

from lab.episode import ExpertDriver, rollout
from scenarios.needle_pickup import NeedlePickup
from scenarios.scenario import Scenario


class MisjudgingExpert(ExpertDriver):
    """The needle expert aiming as if the needle were turned by `heading_error` radians."""

    def __init__(self, heading_error: float) -> None:
        self.heading_error = heading_error

    def reset(self, scenario: Scenario) -> None:
        task = scenario.task
        assert isinstance(task, NeedlePickup)
        rng = np.random.default_rng(scenario.seed)
        scenario.expert = task.expert(rng, heading_error=self.heading_error)


def outcome(scenario: Scenario, seed: int, heading_error: float) -> dict[str, bool]:
    """The final flags of one expert episode on `seed` that misjudges the heading by
    `heading_error` radians."""
    return rollout(scenario, seed, MisjudgingExpert(heading_error), images=False).flags


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="nominal seeds per error")
    parser.add_argument("--step", type=int, default=15, help="degrees between errors (divides 180)")
    args = parser.parse_args()
    if args.seeds < 1 or args.step < 1 or 180 % args.step:
        raise SystemExit("--seeds must be >= 1 and --step a divisor of 180")
    start = time.time()
    errors = range(0, 181, args.step)
    scenario = Scenario("needle_pickup/nominal")
    n = args.seeds
    rates: list[float] = []
    print(f"machine: {platform.node()} ({platform.processor() or platform.machine()})")
    print("| heading error (degrees) | success | grasp made | lifted |")
    print("|---|---|---|---|")
    try:
        for degrees in tqdm(errors, desc="heading errors"):
            flags = [
                outcome(scenario, seed, np.radians(degrees if seed % 2 == 0 else -degrees))
                for seed in range(n)
            ]
            success, grasped, lifted = (
                sum(f[key] for f in flags) for key in ("success", "grasped", "lifted")
            )
            rates.append(success / n)
            print(f"| {degrees} | {success}/{n} | {grasped}/{n} | {lifted}/{n} |", flush=True)
    finally:
        scenario.close()
    # A uniform error on [0, 180]: the trapezoid rule over the evenly spaced errors.
    blind = float(np.mean([(a + b) / 2 for a, b in zip(rates[:-1], rates[1:], strict=True)]))
    print(f"\nsuccess averaged over a uniform heading error (a heading-blind expert): {blind:.1%}")
    print(f"total time {time.time() - start:.0f} s")


if __name__ == "__main__":
    main()
