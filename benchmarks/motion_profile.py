"""The nominal motion at 240 Hz: how the arm moves when the scripted expert streams its targets at
10 Hz through `interpolate_jp` (`Scenario.step`).

    .venv/bin/python benchmarks/motion_profile.py [--episodes 10]

Per task, over nominal expert episodes (seeds 0, 1, ...): the measured joint speed at the control
boundaries against the commanded one (median over the joints and boundaries where the arm moves),
and the measured joint velocity, acceleration and jerk (finite differences at 240 Hz) as
fractions of the PSM's limits: the largest, and the 99th percentile. Prints a markdown table.
"""

from __future__ import annotations

import argparse

import numpy as np
from machine import describe

from intervene.motion import MotionLog, derivative
from lab.episode import ExpertDriver, Frame, Hook, rollout
from scenarios import Scenario
from scenarios.base import TASKS
from twin.constants import (
    ACCELERATION_LIMITS,
    CONTROL_PERIOD,
    JERK_LIMITS,
    PHYSICS_HZ,
    SUBSTEPS,
    VELOCITY_LIMITS,
)

MOVING = 0.02
"""A joint moves when its commanded speed is above this share of its velocity limit."""


class Motion(Hook):
    """Logs every physics step and, at every control boundary, the commanded joint velocity."""

    def __init__(self) -> None:
        self.logs: list[MotionLog] = []
        self.commanded: list[list[np.ndarray]] = []

    def reset(self, scenario: Scenario) -> None:
        assert scenario.world is not None
        psm, log = scenario.world.psm, MotionLog(PHYSICS_HZ)
        scenario.world.substep_hooks.append(lambda _step: log.record(psm))
        self.logs.append(log)
        self.commanded.append([])

    def before(self, scenario: Scenario, frame: Frame) -> None:
        assert scenario.world is not None
        setpoint = scenario.world.psm.setpoint_js().position
        wanted = (np.asarray(frame.action[:6]) - setpoint) / CONTROL_PERIOD
        self.commanded[-1].append(np.clip(wanted, -VELOCITY_LIMITS, VELOCITY_LIMITS))


def profile(task: str, episodes: int) -> dict[str, float]:
    scenario = Scenario(f"{task}/nominal")
    motion = Motion()
    for seed in range(episodes):
        rollout(scenario, seed, ExpertDriver(), hooks=[motion], images=False)
    scenario.close()
    ratios, velocity, acceleration, jerk = [], [], [], []
    for log, commanded in zip(motion.logs, motion.commanded, strict=True):
        measured = np.array(log.velocity)
        for k, wanted in enumerate(commanded[:-1]):
            at_boundary = measured[(k + 1) * SUBSTEPS - 1]  # the last physics step of period k
            moving = np.abs(wanted) > MOVING * VELOCITY_LIMITS
            ratios.extend(at_boundary[moving] / wanted[moving])
        velocity.append(np.abs(measured) / VELOCITY_LIMITS)
        acceleration.append(np.abs(derivative(measured, 1, PHYSICS_HZ)) / ACCELERATION_LIMITS)
        jerk.append(np.abs(derivative(measured, 2, PHYSICS_HZ)) / JERK_LIMITS)
    fractions = {
        name: np.concatenate(values).max(axis=1)
        for name, values in (("velocity", velocity), ("acceleration", acceleration), ("jerk", jerk))
    }
    return {
        "boundaries": len(ratios),
        "ratio": float(np.median(ratios)),
        "ratio_p5": float(np.percentile(ratios, 5)),
        **{f"{n} max": float(v.max()) for n, v in fractions.items()},
        **{f"{n} p99": float(np.percentile(v, 99)) for n, v in fractions.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10, help="nominal episodes per task")
    args = parser.parse_args()
    print(describe())
    header = "| task | boundaries moving | measured/commanded speed median (5th pct) |"
    header += " velocity max (p99) | acceleration max (p99) | jerk max (p99) |"
    print(f"\n{header}\n|---|---|---|---|---|---|")
    for task in TASKS.names():
        p = profile(task, args.episodes)
        print(
            f"| {task} | {p['boundaries']} | {p['ratio']:.3f} ({p['ratio_p5']:.3f}) | "
            f"{p['velocity max']:.3f} ({p['velocity p99']:.3f}) | "
            f"{p['acceleration max']:.2f} ({p['acceleration p99']:.2f}) | "
            f"{p['jerk max']:.1f} ({p['jerk p99']:.1f}) |",
            flush=True,
        )
    print("\nfractions of the PSM's limits, measured joint motion at 240 Hz")


if __name__ == "__main__":
    main()
