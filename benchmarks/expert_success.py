"""Scripted-expert outcome per scenario: success over nominal seeds, failure under each mode.

    .venv/bin/python benchmarks/expert_success.py --nominal 50 --per-mode 20

Prints a markdown table. A failure mode is effective on a seed when the expert fails with the
injection and succeeds on the same seed without it.
"""

from __future__ import annotations

import argparse
import time

from machine import describe
from tqdm import tqdm

from lab.episode import ExpertDriver, rollout
from scenarios.base import TASKS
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
    args = parser.parse_args()
    start = time.time()
    print(describe())
    print("| scenario | seeds | expert success | task failed with injection, succeeded without |")
    print("|---|---|---|---|")
    for task in TASKS.names():
        nominal = outcomes(f"{task}/nominal", range(args.nominal))
        print(
            f"| {task}/nominal | {len(nominal)} | {sum(nominal)}/{len(nominal)} | - |", flush=True
        )
        for failure in failure_names(task):
            failed = outcomes(f"{task}/{failure}", range(args.per_mode))
            effective = sum(not f and n for f, n in zip(failed, nominal, strict=False))
            print(
                f"| {task}/{failure} | {len(failed)} | {sum(failed)}/{len(failed)} | "
                f"{effective}/{len(failed)} |",
                flush=True,
            )
    print(f"\ntotal time {time.time() - start:.0f} s")


if __name__ == "__main__":
    main()
