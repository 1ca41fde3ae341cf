"""How often the hand-off operator completes the task after a failure, with no monitor in the way:
the scripted expert drives until `--delay` steps after the failure's onset (an alarm that came
then), the arm pauses, and the operator (`lab.operators`) drives to the hand-off's step limit.

    .venv/bin/python benchmarks/handoff_recovery.py [--seeds 10] [--delay 3] [--first-seed 0]
        [--task TASK ...]

Per failure mode of every task (or of `--task`; seeds from `--first-seed` on; seeds whose failure
never fires are left out):
the tasks completed, whether the mode is declared recoverable, and the seeds that failed.
Prints a markdown table.
"""

from __future__ import annotations

import argparse

from machine import describe

from intervene.guard import guarded
from intervene.handoff import make_operator
from intervene.interventions import MotionSettings, intervention_kind
from lab import operators  # noqa: F401  (registers the scripted-expert operator)
from lab.closed_loop.record import PSM_LIMITS
from lab.closed_loop.supervised import InterventionTick
from lab.defaults import HANDOFF_EXTRA_STEPS
from scenarios import FAILURES, Scenario
from scenarios.base import TASKS
from scenarios.scenario import failure_names
from twin.constants import PHYSICS_HZ


def drive_to_alarm(scenario: Scenario, seed: int, delay: int) -> bool:
    """Reset to `seed` and let the expert drive until `delay` steps after the failure's onset;
    False if the episode ended with the failure never fired."""
    scenario.reset(seed)
    failure = scenario.failure
    assert failure is not None
    while failure.onset is None or scenario.steps < failure.onset + delay:
        if scenario.done:
            return False
        scenario.step(scenario.expert_action())
    return True


def recovered(scenario: Scenario, seed: int, delay: int) -> bool | None:
    """Whether the operator completed `seed` (None: the failure never fired)."""
    if not drive_to_alarm(scenario, seed, delay):
        return None
    assert scenario.world is not None
    pause = guarded(intervention_kind("pause"), PSM_LIMITS, 1.0 / PHYSICS_HZ, MotionSettings())
    tick = InterventionTick(scenario.world.psm, pause)
    while not tick.done:
        scenario.step_supervised(tick)
    operator = make_operator("scripted_expert", scenario=scenario)
    operator.take_over()
    while scenario.steps < scenario.task.max_steps + HANDOFF_EXTRA_STEPS:
        scenario.step(operator.act(None))
    return bool(scenario.evaluate()["success"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds per failure mode")
    parser.add_argument("--delay", type=int, default=3, help="steps from the onset to the pause")
    parser.add_argument("--first-seed", type=int, default=0, help="the first seed of every row")
    parser.add_argument(
        "--task", action="append", choices=TASKS.names(), help="only these tasks (repeatable)"
    )
    args = parser.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    print(describe())
    print("\n| failure mode | recoverable | completed after the hand-off | failed seeds |")
    print("|---|---|---|---|")
    for task in args.task or TASKS.names():
        totals = {True: [0, 0], False: [0, 0]}
        for mode in failure_names(task):
            name = f"{task}/{mode}"
            scenario = Scenario(name)
            outcomes = {s: recovered(scenario, s, args.delay) for s in seeds}
            scenario.close()
            fired = {s: ok for s, ok in outcomes.items() if ok is not None}
            failed = [s for s, ok in fired.items() if not ok]
            declared = FAILURES.get(name).recoverable
            totals[declared][0] += len(fired) - len(failed)
            totals[declared][1] += len(fired)
            print(
                f"| {name} | {'yes' if declared else 'no'} | {len(fired) - len(failed)}/"
                f"{len(fired)} | {failed or '-'} |",
                flush=True,
            )
        done, of = totals[True]
        print(f"| {task}, recoverable modes | yes | {done}/{of} | |", flush=True)


if __name__ == "__main__":
    main()
