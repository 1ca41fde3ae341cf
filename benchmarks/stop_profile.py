"""How each intervention stops the arm when an alarm lands mid-motion, with no monitor in the way:
the scripted expert drives until `--delay` steps after the failure's onset (for nominal episodes,
a false alarm at a step drawn from the seed), the verdict lands `--latency` seconds into that
control period, and the intervention brings the arm to rest. The stop is measured at 240 Hz by
the run record's code (`intervene.motion.stop_metrics`).

    .venv/bin/python benchmarks/stop_profile.py [--seeds 10] [--delay 3] [--plot stops.png]

Per task and intervention (every failure mode and nominal, seeds 0, 1, ...; seeds whose failure
never fires are left out): the stops within the PSM's limits (commanded position, velocity,
acceleration and jerk; measured velocity), stopping time and tool-tip distance (median and
largest), the largest commanded jerk and measured acceleration as fractions of their limits, and
the largest tracking error, and the stops never at rest (mode and seed).
Prints markdown tables; `--plot` draws stopping distance per intervention.
"""

from __future__ import annotations

import argparse

import numpy as np
from handoff_recovery import drive_to_alarm
from machine import describe

from intervene.guard import guarded
from intervene.interventions import MotionSettings, intervention_kind
from intervene.motion import MotionLog, stop_metrics
from lab.closed_loop.record import PSM_LIMITS
from lab.closed_loop.supervised import InterventionTick, physics_steps
from lab.defaults import PAPER_LATENCY, RETRACT_DISTANCE
from scenarios import Scenario
from scenarios.base import TASKS
from scenarios.scenario import failure_names
from twin.constants import PHYSICS_HZ

SETTLE_STEPS = 10
"""Control periods the arm holds after the intervention's motion, for its rest to be seen."""


def drive_to_false_alarm(scenario: Scenario, seed: int) -> bool:
    """A nominal episode driven by the expert until a step drawn from `seed`."""
    scenario.reset(seed)
    alarm = int(np.random.default_rng(seed).integers(10, scenario.task.max_steps - 10))
    while scenario.steps < alarm:
        scenario.step(scenario.expert_action())
    return True


def stop(scenario: Scenario, intervention: str, latency: float) -> dict:
    """Deliver an alarm `latency` s into the next control period and stop with `intervention`;
    the stop's measures (`stop_metrics`)."""
    assert scenario.world is not None
    psm, log = scenario.world.psm, MotionLog(PHYSICS_HZ)
    scenario.world.substep_hooks.append(lambda _step: log.record(psm))
    kind = intervention_kind(intervention)
    assert kind.motion is not None, f"{intervention} does not stop the arm"
    motion = guarded(kind, PSM_LIMITS, 1.0 / PHYSICS_HZ, MotionSettings(RETRACT_DISTANCE))
    tick = InterventionTick(psm, motion)
    delivery = physics_steps(latency)
    scenario.step(scenario.expert_action(), takeover=tick, at=delivery)
    while not tick.done:
        scenario.step_supervised(tick)
    psm.hold()
    for _ in range(SETTLE_STEPS):
        scenario.step_supervised(lambda: None)
    return stop_metrics(log, delivery, PSM_LIMITS)


def stops(task: str, interventions: list[str], seeds: int, delay: int, latency: float) -> dict:
    """`{intervention: {mode: [stop_metrics, ...]}}` over nominal and every failure mode."""
    found: dict[str, dict[str, list[dict]]] = {name: {} for name in interventions}
    for mode in ["nominal", *failure_names(task)]:
        scenario = Scenario(f"{task}/{mode}")
        for intervention in interventions:
            runs = found[intervention].setdefault(mode, [])
            for seed in range(seeds):
                if mode == "nominal":
                    reached = drive_to_false_alarm(scenario, seed)
                else:
                    reached = drive_to_alarm(scenario, seed, delay)
                if reached:
                    runs.append({**stop(scenario, intervention, latency), "seed": seed})
        scenario.close()
    return found


def _summary(runs: list[dict]) -> str:
    rest = [r["rest_s"] for r in runs]
    rested = [t for t in rest if t is not None]
    distance = [r["distance_mm"] for r in runs]
    kept = sum(r["commanded_within_limits"] for r in runs)
    measured = sum(r["measured_velocity_within_limits"] for r in runs)
    jerk = max(r["commanded_peak_fraction"]["jerk"] for r in runs)
    braking = max(r["measured_peak_fraction"]["acceleration"] for r in runs)
    error = max(r["largest_tracking_error"]["rad"] for r in runs)
    never = len(rest) - len(rested)
    time = f"{np.median(rested):.3f} ({max(rested):.3f})" if rested else "-"
    return (
        f"{len(runs)} | {kept}/{len(runs)} | {measured}/{len(runs)} | {time}"
        f"{f', {never} never at rest' if never else ''} | {np.median(distance):.2f} "
        f"({max(distance):.2f}) | {jerk:.3f} | {braking:.2f} | {error:.4f}"
    )


def plot(path: str, found: dict[str, dict]) -> None:
    """Stopping distance per intervention, one panel per task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(found), figsize=(4.5 * len(found), 3.5), squeeze=False)
    for ax, (task, by_intervention) in zip(axes[0], found.items(), strict=True):
        names = list(by_intervention)
        values = [
            [r["distance_mm"] for runs in by_intervention[n].values() for r in runs] for n in names
        ]
        ax.boxplot(values, tick_labels=names)
        ax.set_title(task, fontsize=9)
        ax.set_ylabel("tool-tip stopping distance (mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds per mode")
    parser.add_argument("--delay", type=int, default=3, help="steps from the onset to the alarm")
    parser.add_argument("--latency", type=float, default=PAPER_LATENCY, help="seconds")
    parser.add_argument("--intervene", default="pause,hold,retract")
    parser.add_argument("--task", action="append", help="a task (default: every task)")
    parser.add_argument("--plot", help="where to draw stopping distance per intervention")
    args = parser.parse_args()
    print(describe())
    interventions = args.intervene.split(",")
    found = {}
    for task in args.task or TASKS.names():
        found[task] = stops(task, interventions, args.seeds, args.delay, args.latency)
        print(
            f"\n{task} | stops | commanded within limits | measured velocity within limits | "
            "stopping time s, median (max) | tip distance mm, median (max) | commanded jerk, max "
            "fraction | measured acceleration, max fraction | tracking error, max rad"
        )
        print("|---" * 9 + "|")
        for intervention, by_mode in found[task].items():
            every = [r for runs in by_mode.values() for r in runs]
            print(f"| {intervention} | {_summary(every)} |", flush=True)
        for intervention, by_mode in found[task].items():
            moving = [
                f"{mode} {r['seed']}"
                for mode, runs in by_mode.items()
                for r in runs
                if r["rest_s"] is None
            ]
            if moving:
                print(f"\n{intervention}, never at rest: {', '.join(moving)}")
        print(f"\n| {task}: tip distance mm, median (max) | " + " | ".join(interventions) + " |")
        print("|---" * (len(interventions) + 1) + "|")
        for mode in found[task][interventions[0]]:
            cells = []
            for intervention in interventions:
                d = [r["distance_mm"] for r in found[task][intervention][mode]]
                cells.append(f"{np.median(d):.2f} ({max(d):.2f})" if d else "-")
            print(f"| {mode} | " + " | ".join(cells) + " |", flush=True)
    if args.plot:
        plot(args.plot, found)


if __name__ == "__main__":
    main()
