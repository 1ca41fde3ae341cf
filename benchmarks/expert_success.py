"""Scripted-expert outcome per scenario: success over nominal seeds, failure under each mode.

    .venv/bin/python benchmarks/expert_success.py --nominal 50 --per-mode 20 --first-seed 1000

Prints a markdown table. A failure mode is effective on a seed when the expert fails with the
injection and succeeds on the same seed without it. A sensing failure (`FailureMode.sensing`)
fails an episode from its onset whatever the task's outcome; its row says so. `--first-seed`
moves the seeds off those the tests use (0-9).
"""

from __future__ import annotations

import argparse
import time

from machine import describe
from tqdm import tqdm

from lab.episode import ExpertDriver, rollout
from scenarios.base import FAILURES, TASKS
from scenarios.scenario import Scenario, failure_names


def outcomes(name: str, seeds: range) -> list[bool]:
    """Whether the scripted expert succeeded on each seed (no images rendered)."""
    scenario = Scenario(name)
    expert = ExpertDriver()
    try:
        return [
            rollout(scenario, s, expert, images=False).flags["success"]
            for s in tqdm(seeds, desc=name, leave=False)
        ]
    finally:
        scenario.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nominal", type=int, default=50, help="nominal seeds per task")
    parser.add_argument("--per-mode", type=int, default=20, help="seeds per failure mode")
    parser.add_argument("--first-seed", type=int, default=0, help="the first seed of every row")
    parser.add_argument(
        "--task", action="append", choices=TASKS.names(), help="only these tasks (repeatable)"
    )
    args = parser.parse_args()
    first = args.first_seed
    start = time.time()
    print(describe())
    print("| scenario | seeds | expert success | task failed with injection, succeeded without |")
    print("|---|---|---|---|")
    for task in args.task or TASKS.names():
        nominal = outcomes(f"{task}/nominal", range(first, first + args.nominal))
        print(
            f"| {task}/nominal | {len(nominal)} | {sum(nominal)}/{len(nominal)} | - |", flush=True
        )
        for failure in failure_names(task):
            failed = outcomes(f"{task}/{failure}", range(first, first + args.per_mode))
            effective = sum(not f and n for f, n in zip(failed, nominal, strict=False))
            sensing = (
                " (sensing: failed from its onset)"
                if FAILURES.get(f"{task}/{failure}").sensing
                else ""
            )
            print(
                f"| {task}/{failure}{sensing} | {len(failed)} | {sum(failed)}/{len(failed)} | "
                f"{effective}/{len(failed)} |",
                flush=True,
            )
    print(f"\ntotal time {time.time() - start:.0f} s")


if __name__ == "__main__":
    main()
